"""The three seed sets: training, validation and test, never mixed.

A run seed names a stream of episodes (services/sim/stepper.py draws the people,
the sensor noise and the pilot of episode e of seed s from their own streams).
Which set a seed belongs to follows from its number alone, so that every tool
and every reader of a result can tell, without a registry to keep in sync:

    set          seeds                   what they are for
    training     0-99, 1000-1999         demonstrations (`collect`, default 0) and
                                         correction rollouts (`dagger`, from 1000)
    test         5000-8999               the reported tables, read once
    validation   every other seed        every choice: rounds, models, gains,
                                         thresholds (`trial`'s default 100)

Seeds used before the sets were named keep their meaning: 0 trained the shipped
models, 100 chose the shipped correction round and every closed-loop table so
far (validation, then), 7000 is Table I's held-out collection (test).

A test seed is to be read once. `TestLedger` keeps every read of a test seed
(which tool, which drivers, when, at which revision) in a JSON-lines file, so that
a second read is visible in the result it produced rather than remembered.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from telesocial.errors import TelesocialError

SeedSet = Literal["training", "validation", "test"]

TRAINING_RANGES = ((0, 100), (1000, 2000))
TEST_RANGE = (5000, 9000)
#: Where reads of test seeds are kept unless a tool is told otherwise.
DEFAULT_LEDGER = Path("results/test-seed-reads.jsonl")


class SeedSetError(TelesocialError, ValueError):
    """A seed used for what its set forbids (choosing on test, judging on training)."""


def seed_set(seed: int) -> SeedSet:
    """The set `seed` belongs to (module docstring)."""
    if seed < 0:
        raise SeedSetError(f"seeds are non-negative, got {seed}")
    if any(lo <= seed < hi for lo, hi in TRAINING_RANGES):
        return "training"
    if TEST_RANGE[0] <= seed < TEST_RANGE[1]:
        return "test"
    return "validation"


def describe(seed: int) -> str:
    """`seed` with its set, for headers: "seed 100 (validation)"."""
    return f"seed {seed} ({seed_set(seed)})"


def require(seed: int, allowed: tuple[SeedSet, ...], purpose: str) -> SeedSet:
    """The set of `seed`; SeedSetError unless it is one of `allowed` for `purpose`."""
    which = seed_set(seed)
    if which not in allowed:
        raise SeedSetError(
            f"seed {seed} is a {which} seed, and {purpose} takes {' or '.join(allowed)} "
            f"seeds ({ranges_text()})"
        )
    return which


def ranges_text() -> str:
    train = ", ".join(f"{lo}-{hi - 1}" for lo, hi in TRAINING_RANGES)
    return f"training {train}; test {TEST_RANGE[0]}-{TEST_RANGE[1] - 1}; validation the rest"


@dataclass(frozen=True)
class Read:
    """One read of a test seed."""

    seed: int
    tool: str
    task: str
    what: tuple[str, ...]
    when: str
    revision: str
    out: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "tool": self.tool,
            "task": self.task,
            "what": list(self.what),
            "when": self.when,
            "revision": self.revision,
            "out": self.out,
        }


class TestLedger:
    """Reads of test seeds, one JSON object per line; a line that does not parse is
    counted in `unreadable` and skipped (the rest stays usable)."""

    __test__ = False  # not a pytest class, whatever its name

    def __init__(self, path: str | Path = DEFAULT_LEDGER) -> None:
        self.path = Path(path)
        self.unreadable = 0

    def reads(self, seed: int | None = None, task: str | None = None) -> list[Read]:
        if not self.path.exists():
            return []
        out: list[Read] = []
        self.unreadable = 0
        for line in self.path.read_text().splitlines():
            if not line.strip():
                continue
            try:
                d = json.loads(line)
                read = Read(
                    int(d["seed"]),
                    str(d["tool"]),
                    str(d["task"]),
                    tuple(str(w) for w in d["what"]),
                    str(d["when"]),
                    str(d["revision"]),
                    str(d["out"]),
                )
            except (ValueError, KeyError, TypeError):
                self.unreadable += 1
                continue
            if (seed is None or read.seed == seed) and (task is None or read.task == task):
                out.append(read)
        return out

    def record(
        self, seed: int, *, tool: str, task: str, what: list[str], revision: str, out: str
    ) -> tuple[Read, list[Read]]:
        """Append a read of test seed `seed`; returns it and the earlier reads of the
        same (seed, task), which the caller reports beside its result."""
        require(seed, ("test",), "the test ledger")
        earlier = self.reads(seed, task)
        read = Read(
            seed,
            tool,
            task,
            tuple(what),
            time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            revision,
            out,
        )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps(read.as_dict(), sort_keys=True) + "\n")
        return read, earlier
