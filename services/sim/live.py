"""The live simulated robot, without Zenoh: ticks, command freshness and control requests.

`services/sim/__main__.py` wires this to a Node. Each tick produces the
messages to publish; the world advances under the freshest `base/cmd_vel`
(or, with `drive="pilot"`, under the in-process expert's own command, for a
stack that has no safety service to relay it).

The base obeys one limiter: the first safety instance whose `base/cmd_vel` it
hears (Twist.instance), for as long as that instance is alive. Commands from
any other are counted (`foreign_commands`, by instance) and ignored: two
limiters driving one base is what a safety layer exists to prevent.

The sim is the stack's clock: every tick, paused or not, it publishes `clock`
(the sim time of its messages, the speed, whether it is paused), and every
other service stamps with that time (telesocial/clock.py). Sim time never runs
back within one sim process: a `reset` starts the new world where the old
clock stood, as a new episode does, so a recording holds one time line.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from schemas.messages import Clock, Header, Message, SimTruth, TrialEvent, Twist
from services.sim.expert.takeover import Takeover, TakeoverJudge
from services.sim.state import TASKS, Task
from services.sim.stepper import SimConfig, SimStepper
from services.sim.visitor import PERSONALITIES, SimulatedVisitor

log = logging.getLogger(__name__)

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
    #: The pilot corrects a policy (services/sim/expert/takeover.py): its commands go out
    #: only while it has taken over, with a trial/event at each takeover and handback.
    #: A recording then holds the corrections alone, which `train` learns from.
    takeover: bool = False
    #: A simulated remote visitor (services/sim/visitor.py PERSONALITIES) watches and
    #: presses trial/feedback while it judges the behaviour bad ("": none).
    visitor: str = ""
    #: A base command older than this (sim seconds) counts as none: the base stops.
    command_timeout: float = 0.5


class LiveSim:
    """Thread-safe: ticks come from a loop, commands and control from workers."""

    def __init__(self, config: LiveConfig, sim_config: SimConfig | None = None) -> None:
        if config.task not in TASKS:
            raise ValueError(f"unknown task {config.task!r}; known: {', '.join(TASKS)}")
        if not config.speed > 0:
            raise ValueError(f"speed must be > 0, got {config.speed}")
        self.config = config
        self.sim_config = sim_config or SimConfig()
        self._lock = threading.Lock()
        self._sim = SimStepper(config.task, self.sim_config, seed=config.seed)
        self._seed = config.seed
        self._command: tuple[float, float, float] | None = None  # v, omega, sim time
        #: The current state was published (and the pilot acted on it): the next tick
        #: moves the world on from it.
        self._observed = False
        self._pilot: Twist | None = None
        self._pending: list[tuple[str, Message]] = []
        self.paused = False
        #: Services the clock waits for (`wait_for`) before it starts.
        self.waiting: set[str] = set()
        self._wait_until = 0.0
        self.ticks = 0
        self.stale_commands = 0
        #: The limiter obeyed (its instance id), and commands heard from any other.
        self.limiter: str | None = None
        self.foreign_commands: Counter[str] = Counter()
        self.judge = TakeoverJudge(config.task, Takeover(), self._sim.world.config.dt)
        self.visitor: SimulatedVisitor | None = None
        if config.visitor:
            if config.visitor not in PERSONALITIES:
                known = ", ".join(PERSONALITIES)
                raise ValueError(f"unknown visitor {config.visitor!r}; known: {known}")
            self.visitor = SimulatedVisitor(
                PERSONALITIES[config.visitor], seed=config.seed, dt=self._sim.world.config.dt
            )
        self._episode_event("episode_start")

    @property
    def period(self) -> float:
        """Wall seconds between ticks."""
        return self._sim.world.config.dt / self.config.speed

    def wait_for(self, services: Iterable[str], timeout: float, now: float) -> None:
        """Hold the clock (paused) until every one of `services` is alive, or `timeout` s.

        A simulated trial should start with the robot's perception, policy, limiter and
        recorder serving, as the lockstep runner's does, not seconds into the episode
        while they are still loading. The clock is published paused meanwhile.
        """
        with self._lock:
            self.waiting = set(services)
            self._wait_until = now + timeout
            self.paused = bool(self.waiting)

    def on_alive(self, service: str, instance: str, alive: bool) -> None:
        """A liveliness change of a service instance (node.watch_alive)."""
        with self._lock:
            if service == "safety" and not alive and instance == self.limiter:
                log.warning("sim: the limiter %s is gone; the next one heard is obeyed", instance)
                self.limiter = None
                self._command = None
            if alive and service in self.waiting:
                self.waiting.discard(service)
                if not self.waiting:
                    log.info("sim: the stack is up, the clock starts")
                    self.paused = False

    def on_base_cmd(self, twist: Twist) -> None:
        with self._lock:
            if self.limiter is None:
                self.limiter = twist.instance
                log.info("sim: obeying the limiter %s", twist.instance or "(no instance id)")
            elif twist.instance != self.limiter:
                self.foreign_commands[twist.instance] += 1
                if sum(self.foreign_commands.values()) in (1, 100, 10_000):
                    log.error(
                        "sim: base commands from a second limiter %s ignored (%d so far); "
                        "obeying %s",
                        twist.instance,
                        self.foreign_commands[twist.instance],
                        self.limiter,
                    )
                return
            self._command = (twist.v, twist.omega, self._sim.now)

    def _base_command(self, pilot: Twist | None) -> tuple[float, float]:
        if self.config.drive == "pilot":
            return (pilot.v, pilot.omega) if pilot is not None else (0.0, 0.0)
        if self._command is None:
            return 0.0, 0.0
        v, omega, received = self._command
        # In sim time: a dead limiter stops the base after the same sim time at any speed.
        if self._sim.now - received > self.config.command_timeout + 1e-9:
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

    def clock(self) -> Clock:
        """The stack clock at the current state (what `tick` publishes first)."""
        return Clock(
            header=Header(stamp=self._sim.now, frame="sim"),
            speed=self.config.speed,
            period=self._sim.world.config.dt,
            paused=self.paused,
        )

    def tick(self, now: float = 0.0) -> list[tuple[str, Message]]:
        """One step: the messages to publish now, in order, the clock first.

        The world first moves on over the tick since the last observation, under
        the command that answered it (received meanwhile), then the new state is
        observed and published: each command acts over the tick after the frame it
        answers, as in the lockstep runner's step, whenever the stack answers within
        a tick. (Observing, then moving under the freshest command, would apply
        every command a tick late: the answer to this frame is not in yet.)

        `now` (monotonic) only ends a `wait_for` that has timed out.
        """
        with self._lock:
            if self.waiting and now >= self._wait_until:
                log.warning(
                    "sim: still no %s after waiting; the clock starts without them",
                    ", ".join(sorted(self.waiting)),
                )
                self.waiting.clear()
                self.paused = False
            if self.waiting:
                return [("clock", self.clock())]  # the episode's start waits: the recorder too
            if self.paused:
                out = [("clock", self.clock()), *self._pending]
                self._pending = []
                return out
            if self._observed:
                self._sim.advance(*self._base_command(self._pilot))
                self.ticks += 1
                if self._sim.done:
                    if self.visitor is not None:
                        self._pending += [
                            ("trial/feedback", m) for m in self.visitor.release(self._sim.now)
                        ]
                        self.visitor.reset()
                    self._episode_event("episode_end")
                    self._sim.new_episode()
                    self.judge.reset()
                    self._episode_event("episode_start")
            out = [("clock", self.clock()), *self._pending]
            self._pending = []
            obs = self._sim.observe()
            out += [
                ("sim/truth", obs.truth),
                ("sensors/laser", obs.laser),
                ("sensors/rgbd", obs.rgbd),
                ("base/odom", obs.odom),
            ]
            if self.visitor is not None:
                out += [("trial/feedback", m) for m in self.visitor.observe(obs.truth)]
            self._pilot = None
            if self.config.pilot:
                self._pilot, selection = self._sim.pilot_act()
                if self._pilot_drives(obs.truth, out):
                    out.append(("pilot/cmd_vel", self._pilot))
                out.append(("pilot/target", selection))
            self._observed = True
            return out

    def _pilot_drives(self, truth: SimTruth, out: list[tuple[str, Message]]) -> bool:
        """Whether the pilot's command goes out this tick (takeover mode: its rule)."""
        if not self.config.takeover:
            return self.config.pilot_commands
        was = self.judge.expert
        now = self.judge.update(truth)
        if now != was:
            kind = "takeover_start" if now else "takeover_end"
            event = TrialEvent(
                header=Header(stamp=self._sim.now),
                kind=kind,
                data={"episode": self._sim.episode, "takeovers": self.judge.takeovers},
            )
            out.append(("trial/event", event))
        return now

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """`sim/control`: status | reset [task] [seed] | pause | resume | speed value |
        pilot [commands] [takeover] (commands true: the pilot drives; false: it only picks
        the target; takeover true: it drives only while correcting a policy)."""
        op = request.get("op", "status")
        with self._lock:
            if op == "pause":
                self.paused = True
            elif op == "resume":
                self.paused = False
                self.waiting.clear()  # an operator's resume does not wait any longer
            elif op == "reset":
                task = request.get("task", self._sim.task)
                seed = request.get("seed", self._seed)
                if task not in TASKS:
                    raise ValueError(f"unknown task {task!r}; known: {', '.join(TASKS)}")
                if not isinstance(seed, int) or isinstance(seed, bool):
                    raise ValueError(f"seed must be an integer, got {seed!r}")
                self._seed = seed
                # The clock runs on from where it stood: one time line per sim process.
                resumed_at = self._sim.now + self._sim.world.config.dt
                self._sim = SimStepper(task, self.sim_config, seed=seed)
                self._sim.clock_offset = resumed_at
                self.judge = TakeoverJudge(task, Takeover(), self._sim.world.config.dt)
                self._command = None
                self._observed = False
                self._pending.append(
                    ("trial/event", TrialEvent(header=Header(stamp=resumed_at), kind="reset"))
                )
                self._episode_event("episode_start")
            elif op == "speed":
                value = request.get("value")
                if not isinstance(value, int | float) or not value > 0:
                    raise ValueError(f"speed needs a positive 'value', got {value!r}")
                self.config = LiveConfig(**{**self.config.__dict__, "speed": float(value)})
            elif op == "pilot":
                changes: dict[str, bool] = {}
                for name, field_ in (("commands", "pilot_commands"), ("takeover", "takeover")):
                    if name in request:
                        value = request[name]
                        if not isinstance(value, bool):
                            raise ValueError(f"pilot needs a boolean {name!r}, got {value!r}")
                        changes[field_] = value
                if not changes:
                    raise ValueError("pilot needs a boolean 'commands' or 'takeover'")
                if changes.get("takeover") is True:
                    self.judge.reset()
                self.config = LiveConfig(**{**self.config.__dict__, **changes})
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
            "waiting_for": sorted(self.waiting),
            "speed": self.config.speed,
            "drive": self.config.drive,
            "pilot_commands": self.config.pilot and self.config.pilot_commands,
            "takeover": self.config.pilot and self.config.takeover,
            "pilot_driving": self.config.pilot
            and (self.judge.expert if self.config.takeover else self.config.pilot_commands),
            "takeovers": self.judge.takeovers,
            "visitor": self.config.visitor,
            "ticks": self.ticks,
            "stale_commands": self.stale_commands,
            "limiter": self.limiter,
            "foreign_commands": dict(self.foreign_commands),
        }
