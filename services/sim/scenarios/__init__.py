"""Seeded, parameterised scenario scripts, one per task; `make_scenario(task)` builds one."""

from __future__ import annotations

from collections.abc import Callable

from services.sim.scenarios.approach import ApproachConfig, ApproachScenario
from services.sim.scenarios.common import BystanderConfig, ClutterConfig, Room, Scenario
from services.sim.scenarios.follow import FollowConfig, FollowScenario
from services.sim.scenarios.group import GroupConfig, GroupScenario

SCENARIOS: dict[str, Callable[[], Scenario]] = {
    "group": GroupScenario,
    "follow": FollowScenario,
    "approach": ApproachScenario,
}


def make_scenario(task: str) -> Scenario:
    """A fresh scenario for `task`; an unknown task fails naming the known ones."""
    try:
        factory = SCENARIOS[task]
    except KeyError:
        raise ValueError(f"unknown task {task!r} (known: {', '.join(sorted(SCENARIOS))})") from None
    return factory()


__all__ = [
    "SCENARIOS",
    "ApproachConfig",
    "ApproachScenario",
    "BystanderConfig",
    "ClutterConfig",
    "FollowConfig",
    "FollowScenario",
    "GroupConfig",
    "GroupScenario",
    "Room",
    "Scenario",
    "make_scenario",
]
