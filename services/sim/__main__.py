"""`python -m services.sim`: the simulated world live, with the expert pilot.

Publishes sensors/laser, sensors/rgbd, base/odom, sim/truth (and, with the
pilot on, pilot/cmd_vel and pilot/target) every tick; drives the world with
base/cmd_vel; answers sim/control (status, reset, pause, resume, speed).
It is the stack's clock: `clock` every tick (paused too), the sim time every
service stamps with. `--wait-for perception,policy,...` holds the clock until
those services are serving (compose.yaml's stack does), so a trial starts with
the whole robot up, as a lockstep run does.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from services.sim.live import LiveConfig, LiveSim
from services.sim.state import TASKS
from services.sim.stepper import SimConfig
from telesocial.config import load_file, with_overrides
from telesocial.node import Node
from telesocial.service import service_main

log = logging.getLogger(__name__)


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", choices=TASKS, default="group")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speed", type=float, default=1.0, help="sim seconds per wall second")
    parser.add_argument(
        "--drive",
        choices=("base", "pilot"),
        default="base",
        help="execute base/cmd_vel (default) or the in-process pilot's own command",
    )
    parser.add_argument("--no-pilot", action="store_true", help="do not run the expert pilot")
    parser.add_argument(
        "--pilot-target-only",
        action="store_true",
        help="the pilot picks the target (pilot/target), sends no pilot/cmd_vel: a policy drives",
    )
    parser.add_argument(
        "--pilot-takeover",
        action="store_true",
        help="the pilot corrects a policy: it sends pilot/cmd_vel only while it has taken "
        "over (services/sim/expert/takeover.py), so a recording holds its corrections",
    )
    parser.add_argument(
        "--visitor",
        default="",
        help="a simulated remote visitor presses trial/feedback (strict, relaxed, proxemic, "
        "kinetic, random, known-distance; services/sim/visitor.py)",
    )
    parser.add_argument(
        "--wizard-rate",
        type=float,
        default=None,
        help="Wizard of Oz: the pilot's deliberately bad actions a minute (feature relevance)",
    )
    parser.add_argument("--sim-config", type=Path, help="SimConfig overrides, JSON or YAML")
    parser.add_argument(
        "--wait-for",
        default="",
        metavar="SERVICES",
        help="comma-separated services (e.g. perception,policy,safety,recorder) whose "
        "liveliness the clock waits for before it starts; published paused meanwhile",
    )
    parser.add_argument(
        "--wait-timeout", type=float, default=60.0, help="wall seconds to wait for them at most"
    )


def start(node: Node, ns: argparse.Namespace) -> None:
    sim_config = load_file(SimConfig, ns.sim_config) if ns.sim_config else SimConfig()
    if ns.wizard_rate is not None:
        sim_config = with_overrides(sim_config, {"pilot": {"wizard_rate": ns.wizard_rate}})
    live = LiveSim(
        LiveConfig(
            task=ns.task,
            seed=ns.seed,
            speed=ns.speed,
            drive=ns.drive,
            pilot=not ns.no_pilot,
            pilot_commands=not ns.pilot_target_only,
            takeover=ns.pilot_takeover,
            visitor=ns.visitor,
        ),
        sim_config,
    )
    if ns.drive == "base":
        node.subscribe("base/cmd_vel", live.on_base_cmd, capacity=4)
    node.queryable("sim/control", live.control)
    waited = [name.strip() for name in ns.wait_for.split(",") if name.strip()]
    if waited:
        live.wait_for(waited, ns.wait_timeout, time.monotonic())
        log.info("sim: the clock waits for %s", ", ".join(waited))
    # For the wait, and for the limiter it obeys: when that one goes, the next is obeyed.
    node.watch_alive(live.on_alive)

    loops = []
    seen = {"foreign": 0}

    def tick() -> None:
        foreign = sum(live.foreign_commands.values())
        if foreign > seen["foreign"]:  # counted for `top --json` too
            node.count("foreign_base_commands", foreign - seen["foreign"])
            seen["foreign"] = foreign
        for name, message in live.tick(time.monotonic()):
            node.publish(name, message)
        for loop in loops:
            loop.period = live.period  # follows a `speed` control request from the next tick

    loops.append(node.every(live.period, tick, name="sim"))


if __name__ == "__main__":
    sys.exit(service_main("sim", start, description=__doc__ or "", add_args=add_args))
