"""The live simulated robot, without Zenoh: ticks, command freshness and control requests.

`services/sim/__main__.py` wires this to a Node. Each tick produces the
messages to publish; the world advances under the freshest `base/cmd_vel`
(or, with `drive="pilot"`, under the in-process expert's own command, for a
stack that has no safety service to relay it).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from schemas.messages import Header, Message, TrialEvent, Twist
from services.sim.state import TASKS, Task
from services.sim.stepper import SimConfig, SimStepper

Drive = Literal["base", "pilot"]


@dataclass(frozen=True)
class LiveConfig:
    task: Task = "group"
    seed: int = 0
    #: Sim seconds per wall second.
    speed: float = 1.0
    drive: Drive = "base"
    #: Run the expert pilot in-process, publishing pilot/cmd_vel and pilot/target.
    pilot: bool = True
    #: Publish the pilot's commands. Off, the pilot only picks the interaction target
    #: (pilot/target) and a policy drives: safety lets fresh pilot commands win.
    pilot_commands: bool = True
    #: A base command older than this (wall seconds) counts as none: the base stops.
    command_timeout: float = 0.5


class LiveSim:
    """Thread-safe: ticks come from a loop, commands and control from workers."""

    def __init__(
        self,
        config: LiveConfig,
        sim_config: SimConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if config.task not in TASKS:
            raise ValueError(f"unknown task {config.task!r}; known: {', '.join(TASKS)}")
        if not config.speed > 0:
            raise ValueError(f"speed must be > 0, got {config.speed}")
        self.config = config
        self.sim_config = sim_config or SimConfig()
        self._clock = clock
        self._lock = threading.Lock()
        self._sim = SimStepper(config.task, self.sim_config, seed=config.seed)
        self._seed = config.seed
        self._command: tuple[float, float, float] | None = None  # v, omega, wall time
        self._pending: list[tuple[str, Message]] = []
        self.paused = False
        self.ticks = 0
        self.stale_commands = 0
        self._episode_event("episode_start")

    @property
    def period(self) -> float:
        """Wall seconds between ticks."""
        return self._sim.world.config.dt / self.config.speed

    def on_base_cmd(self, twist: Twist) -> None:
        with self._lock:
            self._command = (twist.v, twist.omega, self._clock())

    def _base_command(self, pilot: Twist | None) -> tuple[float, float]:
        if self.config.drive == "pilot":
            return (pilot.v, pilot.omega) if pilot is not None else (0.0, 0.0)
        if self._command is None:
            return 0.0, 0.0
        v, omega, received = self._command
        if self._clock() - received > self.config.command_timeout:
            self.stale_commands += 1
            return 0.0, 0.0
        return v, omega

    def _episode_event(self, kind: str) -> None:
        self._pending.append(
            (
                "trial/event",
                TrialEvent(
                    header=Header(stamp=self._sim.now),
                    kind=kind,
                    data={"task": self._sim.task, "seed": self._seed, "episode": self._sim.episode},
                ),
            )
        )

    def tick(self) -> list[tuple[str, Message]]:
        """One step: the messages to publish now, in order."""
        with self._lock:
            out, self._pending = self._pending, []
            if self.paused:
                return out
            obs = self._sim.observe()
            out += [
                ("sim/truth", obs.truth),
                ("sensors/laser", obs.laser),
                ("sensors/rgbd", obs.rgbd),
                ("base/odom", obs.odom),
            ]
            pilot = None
            if self.config.pilot:
                pilot, selection = self._sim.pilot_act()
                if self.config.pilot_commands:
                    out.append(("pilot/cmd_vel", pilot))
                if selection is not None:
                    out.append(("pilot/target", selection))
            self._sim.advance(*self._base_command(pilot))
            self.ticks += 1
            if self._sim.done:
                self._episode_event("episode_end")
                self._sim.new_episode()
                self._episode_event("episode_start")
            return out

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """`sim/control`: status | reset [task] [seed] | pause | resume | speed value |
        pilot commands (true: the pilot drives; false: it only picks the target)."""
        op = request.get("op", "status")
        with self._lock:
            if op == "pause":
                self.paused = True
            elif op == "resume":
                self.paused = False
            elif op == "reset":
                task = request.get("task", self._sim.task)
                seed = request.get("seed", self._seed)
                if task not in TASKS:
                    raise ValueError(f"unknown task {task!r}; known: {', '.join(TASKS)}")
                if not isinstance(seed, int) or isinstance(seed, bool):
                    raise ValueError(f"seed must be an integer, got {seed!r}")
                self._seed = seed
                self._sim = SimStepper(task, self.sim_config, seed=seed)
                self._command = None
                self._pending.append(
                    ("trial/event", TrialEvent(header=Header(stamp=0.0), kind="reset"))
                )
                self._episode_event("episode_start")
            elif op == "speed":
                value = request.get("value")
                if not isinstance(value, int | float) or not value > 0:
                    raise ValueError(f"speed needs a positive 'value', got {value!r}")
                self.config = LiveConfig(**{**self.config.__dict__, "speed": float(value)})
            elif op == "pilot":
                commands = request.get("commands")
                if not isinstance(commands, bool):
                    raise ValueError(f"pilot needs a boolean 'commands', got {commands!r}")
                self.config = LiveConfig(**{**self.config.__dict__, "pilot_commands": commands})
            elif op != "status":
                raise ValueError(
                    f"unknown op {op!r}; known: status, reset, pause, resume, speed, pilot"
                )
            return self.status()

    def status(self) -> dict[str, Any]:
        return {
            "task": self._sim.task,
            "seed": self._seed,
            "episode": self._sim.episode,
            "sim_time": round(self._sim.now, 3),
            "paused": self.paused,
            "speed": self.config.speed,
            "drive": self.config.drive,
            "pilot_commands": self.config.pilot and self.config.pilot_commands,
            "ticks": self.ticks,
            "stale_commands": self.stale_commands,
        }
