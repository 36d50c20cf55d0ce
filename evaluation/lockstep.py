"""The lockstep runner: world → sensors → perception → pilot/policy → safety → world, one process.

Faster than real time, deterministic for a seed, and writing MCAP with exactly
the channels and types a live recording of the same stack has (`sim/truth`
included), so training and evaluation read either alike.

Per tick, in the order the live data flow has:
1. the clock (sim time, as the live sim publishes it for every service); the
   simulated robot senses (laser, RGB-D, odometry) and the truth is taken;
2. the expert pilot acts on the truth: `pilot/cmd_vel` (the demonstration
   label) and `pilot/target` (a new choice, or the standing one refreshed);
3. perception turns the sensor frame into `perception/tracks`;
4. a policy, if one drives, acts on the tracks: `policy/cmd_vel`;
5. safety picks and limits the command that the base executes: `base/cmd_vel`;
6. the world advances one step under that command.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from evaluation.ground_truth import GroundTruthTracks
from evaluation.perception import PERCEPTIONS, Perception, PerceptionInputs
from schemas.mcap_io import McapWriter
from schemas.messages import (
    Clock,
    Detections,
    Header,
    Message,
    Tracks,
    TrialEvent,
    Twist,
)
from services.safety.limiter import SafetyLimiter
from services.sim.state import Task
from services.sim.stepper import Observation, SimConfig, SimStepper


class Policy(Protocol):
    """What drives the robot in place of the pilot (services/policy's interface)."""

    name: str

    def reset(self) -> None: ...
    def act(self, tracks: Tracks) -> tuple[float, float]: ...


class Safety(Protocol):
    def reset(self) -> None: ...
    def limit(self, command: Twist, tracks: Tracks, laser: Detections, now: float) -> Twist: ...


def make_perception(name: str) -> Perception:
    """A perception module by name: ground-truth tracks, the Kalman tracker, or its baseline."""
    if name == "ground_truth":
        return GroundTruthTracks()
    # Imported here: the trackers pull in scipy, which ground-truth runs do not need.
    from evaluation.tracking_perception import naive_perception, tracker_perception

    if name == "tracker":
        return tracker_perception()
    if name == "naive":
        return naive_perception()
    raise ValueError(f"unknown perception {name!r}; known: {', '.join(PERCEPTIONS)}")


class PassThroughSafety:
    """No limiter: the chosen command goes to the base as it is.

    For experiments without the limiter (the default is services/safety's
    SafetyLimiter); the world still clamps the command to the base's own
    velocity and acceleration limits.
    """

    def reset(self) -> None:
        pass

    def limit(self, command: Twist, tracks: Tracks, laser: Detections, now: float) -> Twist:
        return Twist(
            header=Header(stamp=now),
            v=command.v,
            omega=command.omega,
            source=command.source,
            policy=command.policy,
            artifact=command.artifact,
        )


@dataclass
class RunSummary:
    task: str
    seed: int
    steps: int = 0
    episodes: int = 0
    collisions: int = 0
    wizard_steps: int = 0
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    messages: Counter[str] = field(default_factory=Counter)

    @property
    def speedup(self) -> float:
        """Sim time over wall time: how many times faster than real time."""
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else float("inf")

    def as_dict(self) -> dict[str, object]:
        return {
            "task": self.task,
            "seed": self.seed,
            "steps": self.steps,
            "episodes": self.episodes,
            "collisions": self.collisions,
            "wizard_steps": self.wizard_steps,
            "sim_seconds": round(self.sim_seconds, 3),
            "wall_seconds": round(self.wall_seconds, 3),
            "speedup": round(self.speedup, 1),
            "messages": dict(sorted(self.messages.items())),
        }


ProgressFn = Callable[[RunSummary], None]


@dataclass(frozen=True)
class Sensed:
    """What one tick sensed, before anything drives: the policy's input and the label."""

    obs: Observation
    pilot: Twist  # the expert's command on this state (the demonstration label)
    tracks: Tracks
    #: What perception said happened this tick (trial/event: target switches).
    events: tuple[TrialEvent, ...] = ()

    @property
    def stamp(self) -> float:
        return self.obs.truth.header.stamp


class LockstepRunner:
    """Runs one task for a number of steps, writing every message to `writer`."""

    def __init__(
        self,
        task: Task,
        *,
        seed: int = 0,
        config: SimConfig | None = None,
        perception: Perception | None = None,
        policy: Policy | None = None,
        safety: Safety | None = None,
        writer: McapWriter | None = None,
        first_episode: int = 0,
        driver: str = "",
        pilot_labels: bool = True,
    ) -> None:
        """`driver` names who drives in the episode events when no `policy` is given
        (a closed-loop trial acts through `sense`/`actuate`); `pilot_labels=False`
        leaves `pilot/cmd_vel` out of the recording (the caller writes the labels it
        keeps, e.g. only a pilot's takeovers)."""
        self.task = task
        self.seed = seed
        self.sim = SimStepper(task, config, seed=seed, first_episode=first_episode)
        self.driver = driver
        self.pilot_labels = pilot_labels
        self.perception = perception or GroundTruthTracks()
        self.policy = policy
        # The live stack's limiter, so lockstep and live give the same base commands.
        self.safety = safety or SafetyLimiter()
        self.writer = writer
        self.summary = RunSummary(task=task, seed=seed)
        self._episode_steps = 0
        self._episode_collisions = 0

    def emit(self, topic: str, message: Message) -> None:
        """Count `message` and write it, if there is a writer (also for a caller's own)."""
        self.summary.messages[topic] += 1
        if self.writer is not None:
            self.writer.write(topic, message)

    def _event(self, kind: str, **data: str | int | float | bool) -> None:
        self.emit(
            "trial/event", TrialEvent(header=Header(stamp=self.sim.now), kind=kind, data=data)
        )

    def start_episode(self) -> None:
        """Reset perception, safety and the policy for the sim's current episode, logged."""
        self.perception.reset()
        self.safety.reset()
        if self.policy is not None:
            self.policy.reset()
        self._episode_steps = 0
        self._episode_collisions = 0
        self.summary.episodes += 1
        self._event(
            "episode_start",
            task=self.task,
            seed=self.seed,
            episode=self.sim.episode,
            driver=self.policy.name if self.policy else (self.driver or "pilot"),
        )

    def end_episode(self, truncated: bool) -> None:
        self._event(
            "episode_end",
            episode=self.sim.episode,
            steps=self._episode_steps,
            collisions=self._episode_collisions,
            truncated=truncated,
        )

    def sense(self) -> Sensed:
        """Steps 1-3 of a tick: the clock, sensing, the pilot and perception, all emitted."""
        obs = self.sim.observe()
        stamp = obs.truth.header.stamp
        clock = Clock(header=Header(stamp=stamp, frame="sim"), period=self.sim.world.config.dt)
        for topic, message in (
            ("clock", clock),
            ("sim/truth", obs.truth),
            ("sensors/laser", obs.laser),
            ("sensors/rgbd", obs.rgbd),
            ("base/odom", obs.odom),
        ):
            self.emit(topic, message)
        pilot_cmd, selection = self.sim.pilot_act()
        if self.pilot_labels:
            self.emit("pilot/cmd_vel", pilot_cmd)
        self.emit("pilot/target", selection)
        action = self.sim.last_action
        tracks = self.perception.perceive(
            PerceptionInputs(
                laser=obs.laser,
                rgbd=obs.rgbd,
                odom=obs.odom,
                selection=selection,
                state=self.sim.world.state,
                target_id=None if action is None else action.target_id,
                stamp=stamp,
            )
        )
        self.emit("perception/tracks", tracks)
        # A tracker's target switches, recorded as the live service publishes them.
        drain = getattr(self.perception, "drain_events", None)
        events = tuple(drain()) if drain is not None else ()
        for event in events:
            self.emit("trial/event", event)
        return Sensed(obs=obs, pilot=pilot_cmd, tracks=tracks, events=events)

    def policy_command(
        self, sensed: Sensed, v: float, omega: float, name: str, artifact: str
    ) -> Twist:
        """A policy's (v, ω) for this tick as the `policy/cmd_vel` message, emitted."""
        command = Twist(
            header=Header(stamp=sensed.stamp),
            v=v,
            omega=omega,
            source="policy",
            policy=name,
            artifact=artifact,
        )
        self.emit("policy/cmd_vel", command)
        return command

    def actuate(self, sensed: Sensed, command: Twist) -> Twist:
        """Steps 5-6: safety limits `command`, the base executes it, the world advances."""
        base = self.safety.limit(command, sensed.tracks, sensed.obs.laser, sensed.stamp)
        self.emit("base/cmd_vel", base)
        action = self.sim.last_action
        if action is not None and action.wizard_action:
            self.summary.wizard_steps += 1
        self.sim.advance(base.v, base.omega)
        if self.sim.world.state.collision:
            self.summary.collisions += 1
            self._episode_collisions += 1
        self._episode_steps += 1
        self.summary.steps += 1
        return base

    def step(self) -> Observation:
        """One tick of the whole stack (see the module docstring)."""
        sensed = self.sense()
        command = sensed.pilot
        if self.policy is not None:
            v, omega = self.policy.act(sensed.tracks)
            artifact = getattr(self.policy, "artifact", "")
            command = self.policy_command(sensed, v, omega, self.policy.name, artifact)
        self.actuate(sensed, command)
        return sensed.obs

    def run(
        self,
        steps: int,
        *,
        progress: ProgressFn | None = None,
        progress_every: int = 1000,
    ) -> RunSummary:
        """Run exactly `steps` ticks, episode after episode; the last may be cut short."""
        started = time.perf_counter()
        self.start_episode()
        while True:
            self.step()
            if progress is not None and self.summary.steps % progress_every == 0:
                self.summary.wall_seconds = time.perf_counter() - started
                self.summary.sim_seconds = self.summary.steps * self.sim.world.config.dt
                progress(self.summary)
            if self.summary.steps >= steps:
                self.end_episode(truncated=not self.sim.done)
                break
            if self.sim.done:
                self.end_episode(truncated=False)
                self.sim.new_episode()
                self.start_episode()
        self.summary.wall_seconds = time.perf_counter() - started
        self.summary.sim_seconds = self.summary.steps * self.sim.world.config.dt
        return self.summary
