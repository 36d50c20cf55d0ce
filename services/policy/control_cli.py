"""`telesocial policy list | use NAME[@ARTIFACT] | shadow NAME[@ARTIFACT] | shadow --stop |
promote | status`: policy/control queries from the command line (CONTROL.md)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from telesocial.client import add_client_args, control_query

OPS = ("list", "use", "shadow", "promote", "status")


def add_policy_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("op", choices=OPS)
    parser.add_argument("spec", nargs="?", default=None, help="NAME[@ARTIFACT] (use, shadow)")
    parser.add_argument("--stop", action="store_true", help="shadow: stop the shadow policy")
    parser.add_argument(
        "--no-wait", action="store_true", help="use/shadow: reply at once, do not wait the swap"
    )
    add_client_args(parser)
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds to wait for a reply")
    parser.add_argument("--json", action="store_true", help="the raw JSON reply (for scripts)")


def request_of(ns: argparse.Namespace) -> dict[str, Any]:
    """The policy/control request of a command line; ValueError for a bad one."""
    if ns.op in ("use", "shadow"):
        if ns.op == "shadow" and ns.stop:
            if ns.spec is not None:
                raise ValueError("shadow --stop takes no NAME")
            return {"op": "shadow", "policy": None}
        if ns.spec is None:
            raise ValueError(f"{ns.op} needs NAME[@ARTIFACT]")
        return {"op": ns.op, "policy": ns.spec, "wait": not ns.no_wait}
    if ns.spec is not None or ns.stop:
        raise ValueError(f"{ns.op} takes no NAME nor --stop")
    return {"op": ns.op}


def policy_main(ns: argparse.Namespace) -> int:
    """Send the query, print the reply; 1 if nobody answered or the service refused."""
    try:
        request = request_of(ns)
    except ValueError as exc:
        print(f"telesocial policy: {exc}", file=sys.stderr)
        return 2
    return control_query(
        ns, "policy", "policy/control", request, "no policy service", describe=describe
    )


def shown(name: str, path: str, artifact: str) -> str:
    """`dbsoc@models/dbsoc-group (51be8126)`, `hardcoded`, or "—" for none."""
    if not name:
        return "—"
    if not artifact:
        return name
    return f"{name}@{path} ({artifact[:8]})" if path else f"{name}@{artifact[:12]}"


def _ms(value: Any) -> str:
    return "—" if value is None else f"{value:.1f} ms"


def describe(reply: dict[str, Any]) -> str:
    """A policy/control reply as a person reads it (`--json` for the raw one)."""
    op = reply.get("op", "")
    active = shown(
        reply.get("active", ""), reply.get("active_path", ""), reply.get("active_artifact", "")
    )
    shadow = shown(
        reply.get("shadow", ""), reply.get("shadow_path", ""), reply.get("shadow_artifact", "")
    )
    if op == "list":
        lines = ["policies: " + ", ".join(p["name"] for p in reply.get("policies", []))]
        lines.append(f"artifacts in {reply.get('model_dir', '?')}/:")
        specs = [f"{a['policy']}@{a['artifact']}" for a in reply.get("artifacts", [])]
        width = max([28, *(len(s) + 1 for s in specs)])  # one column, however long a name
        for spec, a in zip(specs, reply.get("artifacts", []), strict=True):
            lines.append(f"  {spec:<{width}} task {a['task'] or '—':<8} {a['content_hash'][:8]}")
        lines += [f"  unreadable: {u}" for u in reply.get("unreadable", [])]
        return "\n".join(lines)
    if op == "status":
        divergence = reply.get("shadow_divergence")
        return "\n".join(
            [
                f"active   {active}",
                f"shadow   {shadow}"
                + ("" if divergence is None else f" (divergence {divergence:.3f})"),
                f"ticks    {reply.get('ticks', 0)}, latency p50 "
                f"{_ms(reply.get('latency_p50_ms'))}, p99 {_ms(reply.get('latency_p99_ms'))}, "
                f"overruns {reply.get('overruns', 0)}, "
                f"errors {reply.get('errors', 0)}",
                f"swaps    {reply.get('swaps', 0)} ({reply.get('failed_swaps', 0)} failed, "
                f"{reply.get('fallbacks', 0)} fallbacks); last: {reply.get('last_swap') or '—'}",
                f"warm     {', '.join(reply.get('kept_warm', [])) or '—'}"
                + (f"; preparing {reply['preparing']}" if reply.get("preparing") else ""),
            ]
            + ([f"error    {reply['last_error']}"] if reply.get("last_error") else [])
        )
    if op in ("use", "promote", "shadow", "unshadow"):
        if reply.get("pending"):
            return f"{op}: requested; preparing (see `telesocial policy status`)"
        if not reply.get("changed", True):
            return f"{op}: {active} is already active"
        if op == "unshadow":
            return "shadow stopped"
        target = shadow if op == "shadow" else active
        warm = reply.get("warmup_steps")
        extra = (
            ""
            if warm is None
            else f", warmed up on {warm} steps"
            + ("" if reply.get("exact", True) else " (history overflowed: not exact)")
        )
        verb = "shadowing" if op == "shadow" else "now active"
        return f"{verb}: {target}{extra}; {_ms(reply.get('latency_ms'))}"
    return json.dumps(reply, indent=2)
