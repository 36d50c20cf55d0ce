"""Closed-loop episodes: a driver (the expert, or a policy) drives the lockstep stack itself.

An episode is (task, seed, episode number): the same people, the same sensor
noise and the same pilot for every driver (services/sim/stepper.py draws each
from its own stream of (seed, episode)), so that drivers are compared on the
same situations. Each tick runs the lockstep runner's own data flow
(`LockstepRunner.sense` / `actuate`), with the Kalman tracker or ground truth as
perception and the live stack's safety limiter; the expert pilot acts on every
state, so its command is the label of every state the driver visits (what
DAgger needs) and its goal pose is in the truth that the metrics read.

Who drives a tick:
- `expert`: the pilot, always (a row of the trial like any other);
- `expert:noise=…,delay=…` and `random` (evaluation/degraded.py): the pilot's
  command made worse on purpose, or a random walk, driving as a policy does
  (known-bad drivers, to check that the metrics rank them below the expert);
- a policy, unless a `Correction` hands the tick to the expert:
  `Mixing(beta)` (DAgger: the expert drives each 2 s segment with probability
  β) or `Takeover` (the paper's pilot correcting: the expert takes over when
  the robot is too far, has lost the target, faces away or is too close, and
  hands back once it has recovered).

`run_episodes` steps many episodes together with one batched forward pass of
the policy per tick (services/policy/batch.py) and, with `jobs > 1`, splits
them over processes. `batch=1, jobs=1` is the plain sequential runner.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.degraded import EXPERT as EXPERT  # re-exported: the expert driver's name
from evaluation.degraded import DegradedPilot, is_expert_driven, parse_degraded
from evaluation.lockstep import LockstepRunner, Sensed, make_perception
from evaluation.social_metrics import Tick, episode_metrics
from schemas.mcap_io import McapWriter
from schemas.messages import SimTruth, Twist
from services.sim.expert.takeover import Takeover, TakeoverJudge
from services.sim.state import Task


@dataclass(frozen=True)
class Mixing:
    """DAgger's mixture: the expert drives each `segment_s` segment with probability `beta`.

    Segments rather than ticks: a pilot handing the joystick back and forth ten
    times a second is not a pilot, and the policy needs a few ticks of its own to
    drift into the states it would visit."""

    beta: float
    segment_s: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.beta <= 1.0 or self.segment_s <= 0:
            raise ValueError(f"beta must be in [0, 1] and segment_s positive: {self}")


Correction = Mixing | Takeover


class MixingJudge:
    """DAgger's coin per segment, from its own stream of (seed, episode)."""

    def __init__(self, rule: Mixing, dt: float, seed: int, episode: int) -> None:
        self.rule = rule
        self.segment = max(1, round(rule.segment_s / dt))
        self.rng = np.random.default_rng([seed, episode, 7])
        self.step = 0
        self.expert = False
        self.takeovers = 0

    def update(self, truth: SimTruth) -> bool:
        if self.step % self.segment == 0:
            was = self.expert
            self.expert = bool(self.rng.random() < self.rule.beta)
            self.takeovers += self.expert and not was
        self.step += 1
        return self.expert


@dataclass(frozen=True)
class EpisodeKey:
    seed: int
    episode: int


@dataclass
class EpisodeResult:
    task: str
    driver: str
    seed: int
    episode: int
    metrics: dict[str, float]
    takeovers: int = 0
    labels: int = 0  # pilot/cmd_vel messages written (the data a correction round adds)

    def row(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "driver": self.driver,
            "seed": self.seed,
            "episode": self.episode,
            "takeovers": self.takeovers,
            "labels": self.labels,
            **{
                k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in self.metrics.items()
            },
        }


class EpisodeSim:
    """One closed-loop episode, driven a tick at a time: `sense()`, then `apply(...)`.

    `labels`: which expert commands the recording keeps on `pilot/cmd_vel` —
    "all" (every visited state: DAgger's labels, and what a collection has) or
    "expert" (only the ticks the expert drove: a pilot's takeovers).
    """

    def __init__(
        self,
        task: Task,
        key: EpisodeKey,
        *,
        driver: str,
        perception: str = "tracker",
        writer: McapWriter | None = None,
        correction: Correction | None = None,
        labels: str = "all",
        max_steps: int | None = None,
    ) -> None:
        if labels not in ("all", "expert"):
            raise ValueError(f"labels must be 'all' or 'expert', got {labels!r}")
        self.task = task
        self.key = key
        self.driver = driver
        self.labels = labels
        self.runner = LockstepRunner(
            task,
            seed=key.seed,
            first_episode=key.episode,
            perception=make_perception(perception),
            writer=writer,
            driver=driver,
            pilot_labels=labels == "all",
        )
        dt = self.runner.sim.world.config.dt
        self.dt = dt
        self.judge: TakeoverJudge | MixingJudge | None = None
        if isinstance(correction, Takeover):
            self.judge = TakeoverJudge(task, correction, dt)
        elif isinstance(correction, Mixing):
            self.judge = MixingJudge(correction, dt, key.seed, key.episode)
        self.max_steps = max_steps
        self.ticks: list[Tick] = []
        self.label_count = 0
        self._sensed: Sensed | None = None
        self.runner.start_episode()

    @property
    def done(self) -> bool:
        return self.runner.sim.done or (
            self.max_steps is not None and len(self.ticks) >= self.max_steps
        )

    def sense(self) -> Sensed:
        self._sensed = self.runner.sense()
        if self.labels == "all":
            self.label_count += 1
        return self._sensed

    def apply(
        self, action: tuple[float, float] | None, name: str = "", artifact: str = ""
    ) -> Twist:
        """Drive this tick with the policy's `action` (None: the expert drives)."""
        sensed = self._sensed
        if sensed is None:
            raise RuntimeError("apply() before sense()")
        self._sensed = None
        truth = sensed.obs.truth
        expert = action is None or (self.judge is not None and self.judge.update(truth))
        command = sensed.pilot
        if action is not None:
            policy_cmd = self.runner.policy_command(sensed, action[0], action[1], name, artifact)
            if not expert:
                command = policy_cmd
        if expert and self.labels == "expert":
            self.runner.emit("pilot/cmd_vel", sensed.pilot)
            self.label_count += 1
        base = self.runner.actuate(sensed, command)
        reasons = tuple(getattr(self.runner.safety, "reasons", ()))
        variant = self.runner.sim.world.state.variant
        switches = sum(e.kind == "target_switch" for e in sensed.events)
        self.ticks.append(Tick(truth, base.v, base.omega, reasons, expert, variant, switches))
        return base

    def finish(self) -> EpisodeResult:
        self.runner.end_episode(truncated=not self.runner.sim.done)
        return EpisodeResult(
            task=self.task,
            driver=self.driver,
            seed=self.key.seed,
            episode=self.key.episode,
            metrics=episode_metrics(self.task, self.ticks, self.dt),
            takeovers=0 if self.judge is None else self.judge.takeovers,
            labels=self.label_count,
        )


@dataclass(frozen=True)
class Job:
    """Episodes for one driver, run in one process (picklable: what a worker gets)."""

    task: Task
    driver: str  # "expert" or a policy spec NAME[@ARTIFACT]
    keys: tuple[EpisodeKey, ...]
    perception: str = "tracker"
    model_dir: str = "models"
    batch: int = 16
    correction: Correction | None = None
    labels: str = "all"
    record_dir: str | None = None  # one MCAP per episode here
    max_steps: int | None = None
    name: str = ""  # the driver's name in results and files (default: the spec)
    threads: int = 1
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return self.name or self.driver


def episode_file(root: str | Path, label: str, key: EpisodeKey) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in label)
    return Path(root) / f"{safe}-s{key.seed}-e{key.episode:04d}.mcap"


def _writer(job: Job, key: EpisodeKey) -> McapWriter | None:
    if job.record_dir is None:
        return None
    path = episode_file(job.record_dir, job.label, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    return McapWriter(
        path,
        metadata={
            "task": job.task,
            "seed": str(key.seed),
            "episode": str(key.episode),
            "driver": job.label,
            "perception": job.perception,
            **{k: str(v) for k, v in job.extra.items()},
        },
    )


def iter_job(job: Job) -> Iterator[EpisodeResult]:
    """Run `job`'s episodes, `job.batch` at a time, yielding each result as it ends."""
    import torch

    torch.set_num_threads(job.threads)
    actor = None
    degradation = parse_degraded(job.driver)
    degraded: list[DegradedPilot | None] = [None] * job.batch
    if not is_expert_driven(job.driver):
        from services.policy.batch import batch_actor
        from services.policy.catalog import load_policy, parse_spec

        policy = load_policy(parse_spec(job.driver), job.model_dir, job.task)
        actor = batch_actor(policy, job.batch)
    queue = deque(job.keys)
    slots: list[tuple[EpisodeSim, McapWriter | None] | None] = [None] * job.batch
    while queue or any(s is not None for s in slots):
        for i in range(job.batch):
            if slots[i] is None and queue:
                key = queue.popleft()
                writer = _writer(job, key)
                sim = EpisodeSim(
                    job.task,
                    key,
                    driver=job.label,
                    perception=job.perception,
                    writer=writer,
                    correction=job.correction,
                    labels=job.labels,
                    max_steps=job.max_steps,
                )
                slots[i] = (sim, writer)
                if actor is not None:
                    actor.reset(i)
                if degradation is not None:
                    degraded[i] = DegradedPilot(degradation, sim.dt, key.seed, key.episode)
        active = [i for i, s in enumerate(slots) if s is not None]
        sensed = [slots[i][0].sense() for i in active]  # type: ignore[index]
        if degradation is not None:
            actions: list[tuple[float, float] | None] = [
                degraded[i].command(s.pilot.v, s.pilot.omega)  # type: ignore[union-attr]
                for i, s in zip(active, sensed, strict=True)
            ]
        elif actor is None:
            actions = [None] * len(active)
        else:
            out = actor.act(active, [s.tracks for s in sensed])
            actions = [(float(v), float(w)) for v, w in out]
        for i, action in zip(active, actions, strict=True):
            sim, writer = slots[i]  # type: ignore[misc]
            name = actor.name if actor else job.label if degradation else ""
            sim.apply(action, name, actor.artifact if actor else "")
            if sim.done:
                result = sim.finish()
                if writer is not None:
                    writer.close()
                slots[i] = None
                yield result


def _run_job(job: Job, queue: Any) -> int:
    """A worker's share: each result goes to `queue` as its episode ends (progress)."""
    count = 0
    for result in iter_job(job):
        queue.put(result)
        count += 1
    return count


def split_job(job: Job, parts: int) -> list[Job]:
    """`job` as up to `parts` jobs over interleaved shares of its episodes."""
    from dataclasses import replace

    parts = max(1, min(parts, len(job.keys)))
    return [replace(job, keys=job.keys[i::parts]) for i in range(parts)]


ProgressFn = Callable[[EpisodeResult], None]


def run_jobs(
    jobs: Sequence[Job], *, workers: int = 1, progress: ProgressFn | None = None
) -> list[EpisodeResult]:
    """Every job's results, sorted by (driver, seed, episode); over `workers` processes.

    Each job's episodes are shared out over the workers (one share each, so that
    every share batches as many episodes as it can); results come back through a
    queue as episodes end, for `progress`."""
    results: list[EpisodeResult] = []

    def take(result: EpisodeResult) -> None:
        results.append(result)
        if progress is not None:
            progress(result)

    if workers <= 1:
        for job in jobs:
            for result in iter_job(job):
                take(result)
    else:
        import multiprocessing
        import queue as queue_module

        shares = [part for job in jobs for part in split_job(job, workers)]
        expected = sum(len(share.keys) for share in shares)
        with multiprocessing.Manager() as manager:
            inbox = manager.Queue()
            with ProcessPoolExecutor(max_workers=min(workers, len(shares))) as pool:
                futures = [pool.submit(_run_job, share, inbox) for share in shares]
                # Until the last result, not until the workers are seen done: a poll
                # that waits for them after the last result adds its timeout to the run.
                while len(results) < expected:
                    try:
                        take(inbox.get(timeout=0.2))
                    except queue_module.Empty:
                        if all(f.done() for f in futures):
                            break  # a worker failed (raised below), or a result is lost
                for future in futures:
                    future.result()  # a worker's exception, raised here
            while True:
                try:
                    take(inbox.get_nowait())
                except queue_module.Empty:
                    break
    results.sort(key=lambda r: (r.driver, r.seed, r.episode))
    return results


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))
