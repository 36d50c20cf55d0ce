"""The feature-relevance study's protocol (§2, §4): sessions of go-and-return executions.

"A total of 4 sessions ... Each session involved 12 different executions, by
using different trajectories, locations of the interaction target and
configuration of the confederates. That results in 48 trajectories. For each
session, a unique visitor evaluated the robot behavior." Here, per session:

- 12 executions: each of the three confederate configurations (1 interacting,
  2 side by side, 3 apart; services/sim/scenarios/approach.py) with each of two
  target layouts (`near`: the target 4.0-5.0 m from the start, `far`: 5.5-6.5 m),
  twice, in a shuffled order; start pose, target bearing and the confederates'
  exact places drawn per execution;
- a Wizard-of-Oz pilot drives (the expert with `wizard_rate` deliberately bad
  actions a minute, 3 by default: too close, too fast, cutting through, turning
  away; marked in `sim/truth`), to the target and back;
- one simulated visitor (services/sim/visitor.py, a personality per
  session) watches and holds `trial/feedback` while it judges the behaviour bad.

Each execution is one MCAP file (`session<S>/exec<NN>.mcap`), the lockstep
runner's channels plus `trial/feedback`, and `trial/event`s of kind
`trajectory` at the start of each leg with its tags: session, execution,
type (go / return), configuration, layout and visitor.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.lockstep import LockstepRunner, make_perception
from schemas.mcap_io import McapWriter
from schemas.messages import Header, TrialEvent
from services.sim.stepper import SimConfig
from services.sim.visitor import PERSONALITIES, SESSION_VISITORS, SimulatedVisitor
from telesocial.config import with_overrides

LAYOUTS: dict[str, tuple[float, float]] = {"near": (4.0, 5.0), "far": (5.5, 6.5)}
CONFIGURATIONS = (1, 2, 3)
EXECUTIONS_PER_SESSION = 12
DEFAULT_WIZARD_RATE = 3.0


@dataclass(frozen=True)
class Execution:
    session: int  # 1-based
    index: int  # 1-based within the session
    configuration: int
    layout: str
    visitor: str

    @property
    def name(self) -> str:
        return f"session{self.session}/exec{self.index:02d}.mcap"


def plan(
    sessions: int, seed: int = 0, visitors: tuple[str, ...] = SESSION_VISITORS
) -> list[Execution]:
    """Every execution of `sessions` sessions: configurations × layouts × 2, shuffled."""
    out: list[Execution] = []
    for s in range(1, sessions + 1):
        cells = [(c, lay) for c in CONFIGURATIONS for lay in LAYOUTS] * 2
        order = np.random.default_rng([seed, s]).permutation(len(cells))
        visitor = visitors[(s - 1) % len(visitors)]
        out += [Execution(s, i + 1, cells[k][0], cells[k][1], visitor) for i, k in enumerate(order)]
    return out


def _config(execution: Execution, wizard_rate: float) -> SimConfig:
    return with_overrides(
        SimConfig(),
        {
            "world": {
                "approach": {
                    "configurations": [execution.configuration],
                    "path_length": list(LAYOUTS[execution.layout]),
                }
            },
            "pilot": {"wizard_rate": wizard_rate},
        },
    )


def _tag(runner: LockstepRunner, execution: Execution, leg: str) -> None:
    runner.emit(
        "trial/event",
        TrialEvent(
            header=Header(stamp=runner.sim.now),
            kind="trajectory",
            data={
                "session": execution.session,
                "execution": execution.index,
                "type": leg,
                "configuration": execution.configuration,
                "layout": execution.layout,
                "visitor": execution.visitor,
            },
        ),
    )


def run_execution(
    execution: Execution,
    path: Path,
    *,
    seed: int = 0,
    wizard_rate: float = DEFAULT_WIZARD_RATE,
    visitor: SimulatedVisitor | None = None,
    command: str = "",
) -> dict[str, Any]:
    """One execution into `path`; returns its summary (steps, presses, wizard ticks)."""
    visitor = visitor or SimulatedVisitor(
        PERSONALITIES[execution.visitor], seed=seed * 1000 + execution.session
    )
    visitor.reset()
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = {
        "task": "approach",
        "seed": str(seed * 100 + execution.session),
        "episode": str(execution.index),
        "driver": "wizard",
        "perception": "ground_truth",
        "study": "relevance",
        "session": str(execution.session),
        "configuration": str(execution.configuration),
        "layout": execution.layout,
        "visitor": execution.visitor,
        "command": command,
    }
    presses = wizard = steps = 0
    with McapWriter(path, metadata=metadata) as writer:
        runner = LockstepRunner(
            "approach",
            seed=seed * 100 + execution.session,
            first_episode=execution.index,
            config=_config(execution, wizard_rate),
            perception=make_perception("ground_truth"),
            writer=writer,
            driver="wizard",
        )
        runner.start_episode()
        scenario: Any = runner.sim.world.scenario
        leg = "go"
        _tag(runner, execution, leg)
        while not runner.sim.done:
            sensed = runner.sense()
            if leg == "go" and getattr(scenario, "reached", False):
                leg = "return"
                _tag(runner, execution, leg)
            for message in visitor.observe(sensed.obs.truth):
                runner.emit("trial/feedback", message)
                presses += message.pressed
            wizard += bool(sensed.obs.truth.wizard_action)
            runner.actuate(sensed, sensed.pilot)
            steps += 1
        for message in visitor.release(runner.sim.now):
            runner.emit("trial/feedback", message)
        runner.end_episode(truncated=not runner.sim.world.scenario.done(runner.sim.world.state))
    return {
        "file": execution.name,
        "steps": steps,
        "presses": presses,
        "wizard_ticks": wizard,
        "returned": bool(getattr(scenario, "returned", False)),
    }


def collect(
    sessions: int,
    out: Path,
    *,
    seed: int = 0,
    wizard_rate: float = DEFAULT_WIZARD_RATE,
    command: str = "",
    progress: Callable[[str], None] | None = None,
    visitors: tuple[str, ...] = SESSION_VISITORS,
) -> list[dict[str, Any]]:
    """Every execution of the protocol into `out`; one visitor (and its RNG) per session,
    session s the (s-1)-th of `visitors` round robin (a single name: every session's)."""
    unknown = [v for v in visitors if v not in PERSONALITIES]
    if unknown:
        raise ValueError(f"unknown visitors {unknown}; known: {', '.join(PERSONALITIES)}")
    executions = plan(sessions, seed, visitors)
    visitors: dict[int, SimulatedVisitor] = {}
    summaries = []
    started = time.perf_counter()
    for n, execution in enumerate(executions, 1):
        visitor = visitors.setdefault(
            execution.session,
            SimulatedVisitor(
                PERSONALITIES[execution.visitor], seed=seed * 1000 + execution.session
            ),
        )
        summary = run_execution(
            execution,
            out / execution.name,
            seed=seed,
            wizard_rate=wizard_rate,
            visitor=visitor,
            command=command,
        )
        summaries.append(summary | {"session": execution.session, "visitor": execution.visitor})
        if progress is not None:
            bar = "#" * round(30 * n / len(executions))
            progress(
                f"\rrelevance collect: [{bar:<30}] {n}/{len(executions)} executions, "
                f"{time.perf_counter() - started:.0f} s"
            )
    if progress is not None:
        progress("\n")
    return summaries


def stderr_progress(text: str) -> None:
    print(text, end="", file=sys.stderr, flush=True)
