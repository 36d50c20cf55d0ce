"""`telesocial relevance collect | analyze`: the feature-relevance study from one command each.

    telesocial relevance collect --sessions 4 --out data/relevance
    telesocial relevance analyze --data data/relevance --out results/relevance

`collect` runs the protocol (protocol.py); `analyze` reads every MCAP under
`--data` (the protocol's, or live recordings with `trial/feedback`), and writes
`relevance.json` (every split of every evaluation) and `tables.md` (the paper's
Tables 1-4 beside ours, balanced accuracy under both split modes, feature
importance, the visitor's agreement with the wizard, and the paper's claims
checked on these numbers).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from evaluation.relevance.analysis import EVALUATIONS, PAPER, agreement, load_trajectories, run_all
from evaluation.relevance.features import DESCRIPTIONS, FEATURE_SETS
from evaluation.relevance.protocol import DEFAULT_WIZARD_RATE, collect, stderr_progress
from services.sim.visitor import SESSION_VISITORS
from telesocial.provenance import command_line, made, markdown_block


def _pct(stats: dict[str, float]) -> str:
    if stats is None or math.isnan(stats["mean"]):
        return "—"
    return f"{100 * stats['mean']:.0f} ± {100 * stats['sd']:.0f}"


def _ba(block: dict[str, Any]) -> str:
    s = block.get("summary", {}).get("balanced_accuracy")
    if not s or math.isnan(s["mean"]):
        return "—"
    return f"{s['mean']:.3f} ± {s['sd']:.3f}"


def _mean_ba(block: dict[str, Any]) -> float:
    s = block.get("summary", {}).get("balanced_accuracy")
    return math.nan if not s else s["mean"]


def claims(results: dict[str, Any]) -> list[str]:
    """The paper's three claims, checked on the trajectory-held-out balanced accuracies."""
    lines = []
    for mode in ("trajectories", "samples"):
        r = {ev: results[ev][mode]["extended"] for ev in results}
        one = _mean_ba(r["all"]["F1*"])
        split = (_mean_ba(r["go"]["F1*"]) + _mean_ba(r["return"]["F1*"])) / 2
        lines.append(
            f"- ({mode} split) **separate go/return classifiers beat one over all**: "
            f"{'yes' if split > one else 'no'} — F1* balanced accuracy {split:.3f} (mean of go "
            f"and return, configuration 1) against {one:.3f} (all trajectories)."
        )
        better = []
        for ev in ("all", "go", "return"):
            for base in ("F1", "F2", "F3"):
                if base in r[ev] and f"{base}*" in r[ev]:
                    better.append((ev, base, _mean_ba(r[ev][f"{base}*"]) > _mean_ba(r[ev][base])))
        held = sum(b for *_, b in better)
        failing = ", ".join(f"{e} {s}" for e, s, b in better if not b)
        lines.append(
            f"- ({mode} split) **f5, f6 improve every set**: in {held} of {len(better)} "
            f"(evaluation, set) pairs" + (f"; not in {failing}." if failing else ".")
        )
        wins = []
        for ev in ("go", "return"):
            for star in ("", "*"):
                wins.append(_mean_ba(r[ev][f"F2{star}"]) > _mean_ba(r[ev][f"F3{star}"]))
        lines.append(
            f"- ({mode} split) **f3 more relevant than f4** (dropping f4, F2, scores above "
            f"dropping f3, F3): in {sum(wins)} of {len(wins)} comparisons "
            "(go and return, with and without f5, f6)."
        )
    return lines


def markdown(
    results: dict[str, Any], agree: dict[str, Any], info: dict[str, Any], record: dict[str, str]
) -> str:
    out = ["# Feature relevance: AdaBoost with decision stumps on the visitor's button", ""]
    out += [markdown_block(record).rstrip(), ""]
    out += [
        f"{info['trajectories']} trajectories ({info['files']} recordings), "
        f"{info['samples']} samples at 10 Hz; labels extended to one second centred on each "
        "press (the unextended ones are in relevance.json). Percent, mean ± sd over 4 random "
        "80/20 splits; columns are the detected label, each summing to 100 % as in the paper. "
        "No-Social = the button held.",
        "",
        "Features: "
        + "; ".join(f"{k} {v}" for k, v in DESCRIPTIONS.items())
        + ". Sets: "
        + "; ".join(f"{k} = ({', '.join(v)})" for k, v in FEATURE_SETS.items())
        + ".",
        "",
    ]
    for ev in EVALUATIONS:
        title = (
            "All trajectories, all configurations"
            if ev.kind is None
            else f"Type {ev.kind}, configuration 1"
        )
        out += [f"## {title} (paper Table {'1' if ev.kind is None else '2-4'})", ""]
        out += [
            "| set | detected No-Social: true NS / S | detected Social: true NS / S "
            "| paper NS column | paper S column | balanced acc. (samples) "
            "| balanced acc. (trajectories held out) | top features |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for fs in ev.feature_sets:
            block = results[ev.name]["samples"]["extended"][fs]
            held_out = results[ev.name]["trajectories"]["extended"][fs]
            summary = block.get("summary", {})
            conf = summary.get("confusion")
            if conf:
                ns = f"{_pct(conf['No-Social']['No-Social'])} / {_pct(conf['No-Social']['Social'])}"
                so = f"{_pct(conf['Social']['No-Social'])} / {_pct(conf['Social']['Social'])}"
            else:
                ns = so = "—"
            paper = PAPER[ev.name][fs]
            importance = summary.get("importance", {})
            top = ", ".join(
                f"{k} {v:.2f}" for k, v in sorted(importance.items(), key=lambda kv: -kv[1])[:3]
            )
            out.append(
                f"| {fs} | {ns} | {so} | {paper[0]} / {paper[1]} | {paper[2]} / {paper[3]} | "
                f"{_ba(block)} | {_ba(held_out)} | {top} |"
            )
        out.append("")
    out += ["## The visitor against the wizard's marks", ""]
    d = agree["delay_s"]
    out += [
        f"Ticks: precision {agree['tick_precision']:.2f}, recall {agree['tick_recall']:.2f} of the "
        f"held button against the wizard's marked ticks. Actions: {agree['actions_detected']} of "
        f"{agree['wizard_actions']} wizard actions drew a press within them or 2 s after "
        f"(recall {agree['action_recall']:.2f}); delay from the action's start to the press: "
        f"median {d['median']:.2f} s (p10 {d['p10']:.2f}, p90 {d['p90']:.2f}). "
        "The visitor judges what it sees by its own norms, not the wizard's marks: it presses "
        "on the expert's ordinary behaviour where that breaks them, and a bad action shows "
        "only once it has had an effect.",
        "",
        "## The paper's claims, here",
        "",
        *claims(results),
        "",
    ]
    return "\n".join(out) + "\n"


def analyze(
    data: Path, out: Path, *, splits: int = 4, seed: int = 0, stumps: int = 100, command: str = ""
) -> dict[str, Any]:
    files = sorted(data.rglob("*.mcap"))
    if not files:
        raise ValueError(f"no MCAP recordings under {data}")
    trajectories = load_trajectories(files)
    if not trajectories:
        raise ValueError(
            f"no trajectory with truth and people in {len(files)} recordings under {data}"
        )
    results = run_all(trajectories, splits=splits, seed=seed, stumps=stumps)
    agree = agreement(trajectories)
    info = {
        "files": len(files),
        "trajectories": len(trajectories),
        "samples": int(sum(len(t.stamps) for t in trajectories)),
        "splits": splits,
        "seed": seed,
        "stumps": stumps,
    }
    record = made(command or command_line())
    document = record | {"data": info, "agreement": agree, "evaluations": results}
    out.mkdir(parents=True, exist_ok=True)
    (out / "relevance.json").write_text(
        json.dumps(document, indent=1, sort_keys=True, default=float) + "\n"
    )
    (out / "tables.md").write_text(markdown(results, agree, info, record))
    return document


def add_relevance_args(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    c = sub.add_parser("collect", help="run the protocol: sessions of go-and-return executions")
    c.add_argument("--sessions", type=int, default=4)
    c.add_argument("--out", type=Path, required=True)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument(
        "--wizard-rate", type=float, default=DEFAULT_WIZARD_RATE, help="bad actions a minute (3)"
    )
    c.add_argument(
        "--visitors",
        default=",".join(SESSION_VISITORS),
        help=f"visitor per session, round robin (default {','.join(SESSION_VISITORS)}; "
        f"controls: random, known-distance)",
    )
    c.add_argument("--quiet", action="store_true")
    a = sub.add_parser("analyze", help="AdaBoost with stumps over f1-f6: the paper's tables")
    a.add_argument("--data", type=Path, required=True)
    a.add_argument("--out", type=Path, required=True)
    a.add_argument("--splits", type=int, default=4)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--stumps", type=int, default=100, help="AdaBoost rounds (100)")


def relevance_main(ns: argparse.Namespace) -> int:
    command = getattr(ns, "command_line", "") or command_line()
    try:
        if ns.action == "collect":
            if ns.sessions < 1:
                raise ValueError("--sessions must be at least 1")
            summaries = collect(
                ns.sessions,
                ns.out,
                seed=ns.seed,
                wizard_rate=ns.wizard_rate,
                command=command,
                progress=None if ns.quiet else stderr_progress,
                visitors=tuple(v.strip() for v in ns.visitors.split(",") if v.strip()),
            )
            presses = sum(s["presses"] for s in summaries)
            print(
                f"relevance collect: {len(summaries)} executions in {ns.out} "
                f"({sum(s['steps'] for s in summaries)} ticks, {presses} presses, "
                f"{sum(not s['returned'] for s in summaries)} not back at the start)"
            )
            return 0
        document = analyze(
            ns.data, ns.out, splits=ns.splits, seed=ns.seed, stumps=ns.stumps, command=command
        )
    except (ValueError, OSError) as exc:
        print(f"telesocial relevance: {exc}", file=sys.stderr)
        return 2
    info = document["data"]
    print(
        f"relevance analyze: {info['trajectories']} trajectories, {info['samples']} samples; "
        f"wrote {ns.out}/tables.md and relevance.json"
    )
    return 0
