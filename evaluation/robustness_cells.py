"""The robustness grid's cells: the axes, the metrics, and each cell's sim config.

See evaluation/robustness.py for what the grid is and how it is run; this
module only says what a cell is, so the runner and the report
(evaluation/robustness_report.py) share it without importing each other.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the simulator loads in the workers, not with the CLI
    from services.sim.stepper import SimConfig

#: The grid's episodes come from this seed: never used to tune the tracker.
GRID_SEED = 2626
#: Tuning (and any diagnosis that leads to a change) runs on this seed only.
TUNING_SEED = 9000
#: Episode length of a grid episode (s): 30 s, not the tasks' 60 s, so that 10
#: episodes x 108 cells fit in about 15 minutes of two cores.
EPISODE_SECONDS = 30.0

TASKS = ("group", "follow")
BYSTANDERS: tuple[tuple[int, int], ...] = ((0, 1), (2, 3), (4, 5))
FP_FACTORS = (1, 2, 3)
MISS_FACTORS = (1, 2, 3)
NOISE_FACTORS = (1, 2)
TRACKERS = ("tracker", "naive")
#: The metrics of the grid, in table order: name, format, higher is better.
METRICS: tuple[tuple[str, str, bool], ...] = (
    ("MOTA", "{:.3f}", True),
    ("IDF1", "{:.3f}", True),
    ("ID_switches", "{:d}", False),
    ("target_accuracy", "{:.3f}", True),
    ("target_switches_per_min", "{:.2f}", False),
)


@dataclass(frozen=True)
class Cell:
    """One condition of the grid."""

    task: str
    bystanders: tuple[int, int]
    fp: int
    miss: int
    noise: int

    @property
    def key(self) -> str:
        lo, hi = self.bystanders
        return f"{self.task}/b{lo}-{hi}/fp{self.fp}/miss{self.miss}/noise{self.noise}"


def cells(tasks: Sequence[str] = TASKS) -> list[Cell]:
    """Every cell of the grid, in a fixed order."""
    return [
        Cell(task, b, fp, miss, noise)
        for task, b, fp, miss, noise in itertools.product(
            tasks, BYSTANDERS, FP_FACTORS, MISS_FACTORS, NOISE_FACTORS
        )
    ]


def config_for(cell: Cell, seconds: float = EPISODE_SECONDS) -> SimConfig:
    """The sim config of a cell: the defaults with its knobs scaled (module docstring)."""
    from services.sim.stepper import SimConfig
    from telesocial.config import with_overrides

    base = SimConfig()
    laser, rgbd = base.sensors.laser, base.sensors.rgbd
    sensors = {
        "laser": {
            "fp_rate": laser.fp_rate * cell.fp,
            "clutter_prob": min(1.0, laser.clutter_prob * cell.fp),
            "miss_prob": min(1.0, laser.miss_prob * cell.miss),
            "sigma": laser.sigma * cell.noise,
        },
        "rgbd": {"miss_prob": min(1.0, rgbd.miss_prob * cell.miss)},
    }
    world = {
        cell.task: {"bystanders": {"count": list(cell.bystanders)}},
        "duration": {cell.task: seconds},
    }
    return with_overrides(base, {"sensors": sensors, "world": world})
