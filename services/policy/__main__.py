"""`python -m services.policy`: the active policy live, hot-swappable mid-trial.

Acts on every `perception/tracks` message (no timer: the control path is
event-driven) and publishes `policy/cmd_vel` stamped with the policy name and
artifact hash (the header stamp is the tracks message's), the shadow's command
on `policy/shadow/cmd_vel`, `policy/status` at 1 Hz and on every change, and
each swap / fallback / failure as a `trial/event`, and, while the active policy
paints its input (DBSoC, CONV), that image on `policy/input` at 5 Hz
(input_view.py). The state machine is
`switcher.PolicySwitcher`; this module only wires it to Zenoh.

`policy/control` (JSON request in the query payload, JSON reply; the full
reference with replies is services/policy/CONTROL.md):

    {"op": "status"}                                   what runs, latency, counters
    {"op": "list"}                                     registered policies, artifacts in --model-dir
    {"op": "use", "policy": "NAME[@ARTIFACT]"}         swap; replies after the first command
    {"op": "shadow", "policy": "NAME[@ARTIFACT]"}      run beside the active one, no control
    {"op": "shadow", "policy": null}                   stop the shadow
    {"op": "promote"}                                  the shadow takes over at the next tick

`use`, `shadow` and `promote` wait for the switch (it happens at the next tracks
message) unless `"wait": false`: then they reply at once with `"pending": true`.
A failure (unknown policy, missing / corrupt / mismatched artifact, non-finite
warm-up output, a swap already in progress, a malformed request) is an error
reply `{"error": "..."}` and changes nothing.

    python -m services.policy [--policy NAME] [--artifact PATH] [--model-dir models]
                              [--policy-config FILE.yaml]
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from schemas.messages import Header, Tracks
from services.policy.base import Policy
from services.policy.catalog import LoadError, Spec, catalog, identify, load_policy, parse_spec
from services.policy.input_view import InputView
from services.policy.registry import create
from services.policy.switcher import BusyError, PolicySwitcher, SwitcherConfig, ValidationError
from telesocial.config import ConfigError, load_file
from telesocial.node import Node
from telesocial.service import service_main

log = logging.getLogger(__name__)

OPS = ("status", "list", "use", "shadow", "promote")


@dataclass(frozen=True)
class PolicyServiceConfig:
    """The service's settings; `--policy-config FILE` overrides, flags override that.

    `policy` / `artifact` are the policy run at start (an artifact path, a name under
    `model_dir` or a content-hash prefix; empty: the newest of that policy there).
    `task` is what a policy named without an artifact is taken for (the newest artifact
    of that task); empty: the task of the artifact it started with. A
    learned policy that cannot be loaded leaves the service on `hardcoded`, with the
    error in the status: the robot never starts without a controller.
    """

    policy: str = "hardcoded"
    artifact: str = ""
    model_dir: str = "models"
    task: str = ""
    status_period: float = 1.0
    #: How long a `use` / `shadow` query waits for its swap before replying "pending".
    reply_timeout: float = 15.0
    switcher: SwitcherConfig = field(default_factory=SwitcherConfig)

    def __post_init__(self) -> None:
        if not self.policy:
            raise ConfigError("policy", "must name a policy")
        if "@" in self.policy:
            raise ConfigError("policy", f"give the artifact separately, got {self.policy!r}")
        if not 0.05 <= self.status_period <= 60:
            raise ConfigError(
                "status_period", f"must be in [0.05, 60] s, got {self.status_period!r}"
            )
        if not 0 < self.reply_timeout <= 600:
            raise ConfigError("reply_timeout", f"must be in (0, 600] s, got {self.reply_timeout!r}")

    @property
    def spec(self) -> Spec:
        return Spec(self.policy, self.artifact or None)


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy-config", type=Path, help="PolicyServiceConfig, JSON or YAML")
    parser.add_argument("--policy", default=None, help="policy at start (default hardcoded)")
    parser.add_argument("--artifact", default=None, help="its artifact (path, name, hash)")
    parser.add_argument("--model-dir", default=None, help="where artifacts live (models/)")
    parser.add_argument(
        "--task", default=None, help="task a bare policy name loads for (the start's)"
    )


def config_from_args(ns: argparse.Namespace) -> PolicyServiceConfig:
    from dataclasses import replace

    config = (
        load_file(PolicyServiceConfig, ns.policy_config)
        if ns.policy_config
        else PolicyServiceConfig()
    )
    overrides = {
        k: v
        for k, v in (
            ("policy", ns.policy),
            ("artifact", ns.artifact),
            ("model_dir", ns.model_dir),
            ("task", ns.task),
        )
        if v is not None
    }
    return replace(config, **overrides)


def initial_policy(config: PolicyServiceConfig) -> tuple[Policy, str]:
    """The policy to start with, and why it is not the configured one ("" if it is)."""
    try:
        return load_policy(config.spec, config.model_dir, config.task), ""
    except LoadError as exc:
        return create("hardcoded"), f"start with {config.spec} failed, running hardcoded: {exc}"


#: Calls of `act` before the service says it is serving: torch's first calls are slow.
WARMUP_CALLS = 3


def warm_up(policy: Policy) -> None:
    """Run the policy a few times on an empty scene (the switcher resets it after), and
    the status's percentiles once.

    First calls allocate and initialise: DBSoC's first `act` took 48 ms and numpy's
    first percentile 19-24 ms here (against ~2 ms and 0.3 ms after), and under load at
    `--speed 5` the first tick stalled the policy 140 ms, 7 ticks. Paid at start, before
    the service says it is serving, not on the robot's first ticks.
    """
    for _ in range(WARMUP_CALLS):
        policy.act(Tracks(header=Header()))
    np.percentile(np.zeros(2), [50, 99])


class PolicyService:
    """The switcher wired to a node. One lock keeps publications in tick order."""

    def __init__(self, node: Node, config: PolicyServiceConfig) -> None:
        self.node = node
        self.config = config
        policy, error = initial_policy(config)
        warm_up(policy)
        model_dir = config.model_dir
        #: What a bare `use NAME` loads for: configured, or what the start was trained on.
        self.task = config.task or policy.task
        self.switcher = PolicySwitcher(
            policy,
            lambda spec: load_policy(spec, model_dir, self.task),
            config.switcher,
            identify=lambda spec: identify(spec, model_dir, self.task),
            wall=node.clock.now,  # status and event stamps: the stack's time
        )
        if error:
            log.error("%s", error)
            self.switcher.last_error = error
            self.switcher.errors += 1
        self._lock = threading.Lock()
        self.input_view = InputView()

    def on_tracks(self, tracks: Tracks) -> None:
        out = self.switcher.tick(tracks)
        with self._lock:
            self.node.publish("policy/cmd_vel", out.command)
            # After the command: the image is for people, never ahead of the base.
            shown = self.input_view.message(self.switcher.active, tracks)
            if shown is not None:
                self.node.publish("policy/input", shown)
            if out.shadow is not None:
                self.node.publish("policy/shadow/cmd_vel", out.shadow)
            for event in out.events:
                self.node.publish("trial/event", event)
                self.node.count(f"event_{event.kind}")
            if out.status_changed:
                self.node.publish("policy/status", self.switcher.status_message())

    def publish_status(self) -> None:
        with self._lock:
            self.node.publish("policy/status", self.switcher.status_message())

    def _flush_events(self) -> None:
        events = self.switcher.take_events()
        if events:
            with self._lock:
                for event in events:
                    self.node.publish("trial/event", event)
                self.node.publish("policy/status", self.switcher.status_message())

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """Answer one policy/control query; a bad request raises (an error reply)."""
        try:
            return self._control(request)
        except Exception:
            self.node.count("control_errors")
            raise
        finally:
            self._flush_events()

    def _control(self, request: dict[str, Any]) -> dict[str, Any]:
        op = request.get("op", "status")
        unknown = sorted(set(request) - {"op", "policy", "wait"})
        if unknown:
            raise ValueError(f"unknown request field(s) {unknown}; known: op, policy, wait")
        if op == "status":
            return {"op": op, **self.switcher.status_dict()}
        if op == "list":
            return {"op": op, **catalog(self.config.model_dir)}
        wait = request.get("wait", True)
        if not isinstance(wait, bool):
            raise ValueError(f"'wait' must be true or false, got {wait!r}")
        if op == "promote":
            return self._wait(op, self.switcher.promote(), wait)
        if op in ("use", "shadow"):
            if "policy" not in request:
                raise ValueError(f"op {op!r} needs 'policy': \"NAME[@ARTIFACT]\"")
            if op == "shadow" and request["policy"] is None:
                return self.switcher.stop_shadow()
            spec = parse_spec(request["policy"])
            future = (self.switcher.use if op == "use" else self.switcher.shadow)(spec)
            return self._wait(op, future, wait)
        raise ValueError(f"unknown op {op!r}; known: {', '.join(OPS)}")

    def _wait(self, op: str, future: Any, wait: bool) -> dict[str, Any]:
        if not wait:
            return {"op": op, "pending": True, **self.switcher.status_dict()}
        try:
            reply: dict[str, Any] = future.result(timeout=self.config.reply_timeout)
        except FutureTimeout:
            return {"op": op, "pending": True, **self.switcher.status_dict()}
        except (LoadError, ValidationError, BusyError):
            self.node.count("swap_failures")
            raise
        self.node.count("swaps" if op != "shadow" else "shadows")
        return reply


def start(node: Node, ns: argparse.Namespace) -> None:
    import torch

    torch.set_num_threads(1)  # the machine is shared; one core for inference is plenty
    service = PolicyService(node, config_from_args(ns))
    # A small queue: a backlog of stale tracks helps nobody, and each drop is counted.
    node.subscribe("perception/tracks", service.on_tracks, capacity=8)
    node.queryable("policy/control", service.control)
    node.every(service.config.status_period, service.publish_status, name="policy-status")


if __name__ == "__main__":
    sys.exit(service_main("policy", start, description=__doc__ or "", add_args=add_args))
