"""World step cost in a crowded room: µs per `World.step` per task, side by side.

The world alone (no sensors, no pilot), with every room at its most crowded:
a group of five, three bystanders, six furniture legs. What lockstep_speed.py
measures adds sensors and the expert on top.
Run: .venv/bin/python bench/world_step_cost.py [--steps N]
"""

from __future__ import annotations

import argparse
import time

from services.sim.world import World, WorldConfig
from telesocial.config import with_overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=600)
    ns = parser.parse_args()
    config = with_overrides(
        WorldConfig(),
        {
            "group": {"others": [4, 4], "bystanders": {"count": [3, 3]}},
            "follow": {"bystanders": {"count": [3, 3]}},
            "clutter": {"count": [6, 6]},
        },
    )
    for task in ("group", "follow", "approach"):
        world = World(task, config, seed=3)
        steps, people = 0, 0
        start = time.perf_counter()
        while not world.done and steps < ns.steps:
            people += len(world.step(0.3, 0.2).people)
            steps += 1
        elapsed = time.perf_counter() - start
        print(f"{task}: {elapsed / steps * 1e6:.0f} us/step, {people / steps:.1f} people")


if __name__ == "__main__":
    main()
