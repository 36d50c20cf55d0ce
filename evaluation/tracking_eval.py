"""Tracking quality: CLEAR-MOT scores of perception/tracks against the simulated truth.

`telesocial eval-tracking F.mcap` scores the tracks of a recording (lockstep or
live, as long as it has sim/truth) with py-motmetrics:

- MOTA = 1 - (misses + false positives + ID switches) / ground-truth objects;
- MOTP: the mean distance (metres) between matched tracks and people;
- IDF1: the F1 score of identities (the share of detections given the right
  identity, over the whole recording);
- ID switches;
- velocity RMSE (m/s, not in the issue; what a policy reading rho_dot, phi_dot
  gets): the matched tracks' (vx, vy) against the people's ground velocity;
- target accuracy: the share of steps, among those where the pilot's true
  target is visible, at which the track marked `is_target` is the one matched
  to the true target.

A track and a person match within 1 m (the gate, in the robot frame). The
ground truth of a step is every person visible to a sensor: in the laser's
range and less than its occlusion fraction hidden behind nearer people, or
likewise in the RGB-D camera's field of view (the sensor models of the
recording's own sim config, read from its metadata). A person that a sensor
missed by chance still counts: the tracker should bridge it. Ids are made
unique per episode (episode × 10⁶ + id), so a person id reused in the next
episode is another person.

`--perception recorded,tracker,naive` scores more than the recorded tracks: the
tracker and its naive baseline re-run offline on the recording's own sensor
frames, odometry and pilot selections, side by side on identical inputs
(replaying the tracker on a file collected with it reproduces its tracks
exactly).

`python -m evaluation.tracking_eval --episodes 50` is the acceptance run: it
collects the given number of seeded episodes of group and follow with the
tracker in the loop, at the default false-positive rate and at twice it, and
scores the tracker against the baseline on each; results go to
results/tracking/ (JSON and Markdown). `--conditions fp2x_clutter` adds a harder
reading of "twice the false positives" (furniture legs too).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from schemas.messages import Detections, Odometry, SimTruth, TargetSelection, Tracks

if TYPE_CHECKING:  # numpy, the simulator and the trackers load when scoring, not with the CLI
    from services.perception.common import PeopleTracker
    from services.sim.sensors import SensorConfig

SCORED_AGAINST = (
    "Scored against: every person a sensor could see at each step (in the laser's range "
    "and not hidden behind nearer people, or likewise in the RGB-D camera's view), as the "
    "recording's sensor models say; a track of anyone else is a false positive."
)
GROUND_TRUTH_NOTE = (
    "These tracks are ground-truth perception's: everyone within 8 m, occluded people "
    "included, so it scores false positives for the people no sensor could see (its MOTA "
    "is below 1 by design; --perception tracker,naive scores the trackers on the same file)."
)

#: A track and a person further apart than this (m) cannot match.
GATE = 1.0
#: Unique ids across episodes: episode * ID_STRIDE + id.
ID_STRIDE = 1_000_000
PERCEPTION_CHOICES = ("recorded", "tracker", "naive")
#: The metrics, in table order: name, motmetrics name, format, higher is better.
METRICS: tuple[tuple[str, str, str, bool], ...] = (
    ("MOTA", "mota", "{:.3f}", True),
    ("MOTP_m", "motp", "{:.3f}", False),
    ("IDF1", "idf1", "{:.3f}", True),
    ("ID_switches", "num_switches", "{:d}", False),
    ("target_accuracy", "", "{:.3f}", True),
)


@dataclass
class Tick:
    """Everything a recording holds for one stamp."""

    stamp: float
    truth: SimTruth | None = None
    laser: Detections | None = None
    rgbd: Detections | None = None
    odom: Odometry | None = None
    selection: TargetSelection | None = None
    tracks: Tracks | None = None


@dataclass
class Recording:
    ticks: list[Tick]
    sensors: SensorConfig = field(default_factory=lambda: _sensor_config())
    person_radius: float = 0.25
    metadata: dict[str, str] = field(default_factory=dict)
    #: Undecodable records skipped while loading, per topic.
    rejected: dict[str, int] = field(default_factory=dict)


_TOPICS = {
    "sim/truth": "truth",
    "sensors/laser": "laser",
    "sensors/rgbd": "rgbd",
    "base/odom": "odom",
    "pilot/target": "selection",
    "perception/tracks": "tracks",
}


def load_recording(path: str | Path, *, strict: bool = False) -> Recording:
    """The ticks of an MCAP recording, grouped by header stamp, and its sim config.

    Undecodable records are skipped and counted (`Recording.rejected`); with
    `strict`, the first one raises SchemaError.
    """
    from schemas.mcap_io import McapReader
    from services.sim.stepper import SimConfig
    from telesocial.config import from_dict

    ticks: dict[float, Tick] = {}
    with McapReader(path, errors="raise" if strict else "skip") as reader:
        metadata: dict[str, str] = {}
        for record in reader.summary()["metadata"]:
            if record["name"] == "telesocial":
                metadata = dict(record["data"])
        for recorded in reader.iter(_TOPICS):
            message = recorded.message
            stamp = message.header.stamp  # type: ignore[attr-defined]
            tick = ticks.get(stamp)
            if tick is None:
                tick = ticks[stamp] = Tick(stamp)
            setattr(tick, _TOPICS[recorded.topic], message)
        rejected = dict(sorted(reader.rejected_by_topic.items()))
    config = SimConfig()
    if "sim_config" in metadata:
        config = from_dict(SimConfig, json.loads(metadata["sim_config"]))
    return Recording(
        ticks=[ticks[s] for s in sorted(ticks)],
        sensors=config.sensors,
        person_radius=config.world.person_radius,
        metadata=metadata,
        rejected=rejected,
    )


def _sensor_config() -> SensorConfig:
    from services.sim.sensors import SensorConfig

    return SensorConfig()


def visible_people(
    truth: SimTruth, sensors: SensorConfig, person_radius: float = 0.25
) -> dict[int, tuple[float, float, float, float]]:
    """The people a sensor can see at this step, by id: robot-frame x, y and ground
    velocity vx, vy rotated into the robot frame (the Track convention)."""
    from services.sim.sensors import scene_of
    from services.sim.state import Person, RobotState, WorldState

    state = WorldState(
        t=truth.header.stamp,
        robot=RobotState(x=truth.robot.x, y=truth.robot.y, theta=truth.robot.theta),
        people=[Person(id=p.id, x=p.x, y=p.y, radius=person_radius) for p in truth.people],
        clutter=[(c.x, c.y) for c in truth.clutter],
        width=truth.width,
        depth=truth.depth,
    )
    scene = scene_of(state)
    laser, rgbd = sensors.laser, sensors.rgbd
    cos_fov = math.cos(math.radians(rgbd.fov_deg) / 2)
    c, s = math.cos(truth.robot.theta), math.sin(truth.robot.theta)
    out: dict[int, tuple[float, float, float, float]] = {}
    for i, person in enumerate(truth.people):
        x, y = scene.people_x[i], scene.people_y[i]
        d, covered = scene.people_dist[i], scene.people_covered[i]
        by_laser = laser.range_min <= d <= laser.range_max and covered < laser.occlusion_fraction
        by_rgbd = (
            rgbd.range_min <= d <= rgbd.range_max
            and x >= cos_fov * d
            and covered < rgbd.occlusion_fraction
        )
        if by_laser or by_rgbd:
            out[person.id] = (x, y, c * person.vx + s * person.vy, c * person.vy - s * person.vx)
    return out


@dataclass
class Score:
    """One perception's scores over a recording."""

    name: str
    metrics: dict[str, float | int]

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, **self.metrics}


def score(
    name: str,
    truths: Sequence[SimTruth],
    tracks: Sequence[Tracks | None],
    sensors: SensorConfig | None = None,
    person_radius: float = 0.25,
    gate: float = GATE,
) -> Score:
    """CLEAR-MOT and target accuracy of `tracks` (one per truth, None: no output) vs the truth."""
    import motmetrics as mm
    import numpy as np

    sensors = sensors or _sensor_config()
    acc = mm.MOTAccumulator(auto_id=False)
    # (frame, true target's unique id, marked track's unique id or None) per scored step.
    targets: list[tuple[int, int, int | None]] = []
    # Per frame: true and tracked velocities by unique id, for the velocity error.
    velocities: list[tuple[dict[int, tuple[float, float]], dict[int, tuple[float, float]]]] = []
    for frame, (truth, out) in enumerate(zip(truths, tracks, strict=True)):
        base = truth.episode * ID_STRIDE
        people = visible_people(truth, sensors, person_radius)
        oids = [base + pid for pid in people]
        shown = [] if out is None else out.tracks
        hids = [base + t.id for t in shown]
        velocities.append(
            (
                {base + pid: (p[2], p[3]) for pid, p in people.items()},
                {base + t.id: (t.vx, t.vy) for t in shown},
            )
        )
        if people and shown:
            gt = np.array([p[:2] for p in people.values()])
            hyp = np.array([(t.x, t.y) for t in shown])
            dist = np.hypot(gt[:, None, 0] - hyp[None, :, 0], gt[:, None, 1] - hyp[None, :, 1])
            dist[dist > gate] = np.nan
        else:
            dist = np.empty((len(oids), len(hids)))
        acc.update(oids, hids, dist, frameid=frame)
        if truth.target_id is not None and truth.target_id in people:
            marked = None if out is None or out.target_id is None else base + out.target_id
            targets.append((frame, base + truth.target_id, marked))
    names = [m for _, m, _, _ in METRICS if m] + [
        "num_objects",
        "num_false_positives",
        "num_misses",
        "num_frames",
        "precision",
        "recall",
    ]
    summary = mm.metrics.create().compute(acc, metrics=names, name=name)
    row = summary.iloc[0]
    metrics: dict[str, float | int] = {}
    for label, key, _fmt, _ in METRICS:
        if key:
            value = row[key]
            metrics[label] = int(value) if key.startswith("num_") else _finite(value)
    pairs = _matched_pairs(acc)
    metrics["target_accuracy"] = _target_accuracy(pairs, targets)
    metrics["target_steps"] = len(targets)
    metrics["velocity_rmse_mps"] = _velocity_rmse(pairs, velocities)
    for key in ("num_objects", "num_false_positives", "num_misses", "num_frames"):
        metrics[key.removeprefix("num_")] = int(row[key])
    metrics["precision"] = _finite(row["precision"])
    metrics["recall"] = _finite(row["recall"])
    return Score(name, metrics)


def _finite(value: Any) -> float:
    value = float(value)
    return round(value, 6) if math.isfinite(value) else float("nan")


def _matched_pairs(acc: Any) -> dict[tuple[int, int], int]:
    """(frame, person's unique id) -> the track matched to them, from motmetrics' events."""
    events = acc.mot_events
    matched = events[events["Type"].isin(["MATCH", "SWITCH"])]
    frames = matched.index.get_level_values("FrameId").to_numpy()
    return {
        (int(frame), int(oid)): int(hid)
        for frame, oid, hid in zip(
            frames.tolist(), matched["OId"].tolist(), matched["HId"].tolist(), strict=True
        )
    }


def _target_accuracy(
    pairs: dict[tuple[int, int], int], targets: list[tuple[int, int, int | None]]
) -> float:
    """Share of target steps whose marked track is the one matched to the true target."""
    if not targets:
        return float("nan")
    right = sum(
        1
        for frame, oid, marked in targets
        if marked is not None and pairs.get((frame, oid)) == marked
    )
    return round(right / len(targets), 6)


def _velocity_rmse(
    pairs: dict[tuple[int, int], int],
    velocities: list[tuple[dict[int, tuple[float, float]], dict[int, tuple[float, float]]]],
) -> float:
    """RMS error (m/s) of the matched tracks' velocity against the people's ground velocity."""
    total, count = 0.0, 0
    for (frame, oid), hid in pairs.items():
        truth, tracked = velocities[frame]
        if oid in truth and hid in tracked:
            (tx, ty), (vx, vy) = truth[oid], tracked[hid]
            total += (vx - tx) ** 2 + (vy - ty) ** 2
            count += 1
    return round(math.sqrt(total / count), 6) if count else float("nan")


# -- replay -----------------------------------------------------------------


def make_tracker(name: str) -> PeopleTracker:
    from services.perception.naive import NaiveTracker
    from services.perception.tracker import Tracker

    if name == "tracker":
        return Tracker()
    if name == "naive":
        return NaiveTracker()
    raise ValueError(f"unknown tracker {name!r}; known: tracker, naive")


def replay(ticks: Iterable[Tick], tracker: PeopleTracker) -> list[Tracks | None]:
    """Run a tracker over recorded sensor frames as the lockstep runner would.

    Reset at every new episode (the runner resets perception at each episode
    start); one output per tick, None where the tick had no sensor frame.
    """
    from services.perception.common import pose_of

    out: list[Tracks | None] = []
    episode: int | None = None
    for tick in ticks:
        if tick.truth is not None and tick.truth.episode != episode:
            episode = tick.truth.episode
            tracker.reset()
        scans = [s for s in (tick.laser, tick.rgbd) if s is not None]
        if not scans:
            out.append(None)
            continue
        out.append(tracker.step(tick.stamp, pose_of(tick.odom), scans, tick.selection))
    return out


def evaluate(recording: Recording, perceptions: Sequence[str]) -> list[Score]:
    """Scores of each named perception over the steps of a recording that have truth."""
    ticks = [t for t in recording.ticks if t.truth is not None]
    truths = [t.truth for t in ticks if t.truth is not None]
    scores = []
    for name in perceptions:
        if name == "recorded":
            tracks: list[Tracks | None] = [t.tracks for t in ticks]
            # A lockstep file says which perception made its tracks; a live one does not
            # (they are the perception service's).
            made_by = recording.metadata.get("perception") or "the perception service"
            label = f"recorded ({made_by})"
        else:
            tracks = replay(ticks, make_tracker(name))
            label = name
        scores.append(score(label, truths, tracks, recording.sensors, recording.person_radius))
    return scores


# -- output -------------------------------------------------------------------


def table(scores: Sequence[Score], title: str = "") -> str:
    """A Markdown table, one column per perception."""
    header = "| metric | " + " | ".join(s.name for s in scores) + " |"
    rule = "|---|" + "---:|" * len(scores)
    lines = [f"**{title}**", ""] if title else []
    lines += [header, rule]
    rows = [(label, fmt) for label, _k, fmt, _b in METRICS] + [
        ("velocity_rmse_mps", "{:.3f}"),
        ("objects", "{:d}"),
        ("false_positives", "{:d}"),
        ("misses", "{:d}"),
        ("frames", "{:d}"),
    ]
    for label, fmt in rows:
        cells = []
        for s in scores:
            value = s.metrics.get(label)
            if value is None or (isinstance(value, float) and math.isnan(value)):
                cells.append("—")
            else:
                cells.append(fmt.format(value))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def better_on_every_metric(ours: Score, baseline: Score) -> dict[str, bool]:
    """Per metric: is `ours` strictly better than the baseline?"""
    out = {}
    for label, _key, _fmt, higher in METRICS:
        a, b = ours.metrics[label], baseline.metrics[label]
        out[label] = bool(a > b) if higher else bool(a < b)
    return out


# -- telesocial eval-tracking ---------------------------------------------------


def add_eval_tracking_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, help="an MCAP file with sim/truth")
    parser.add_argument(
        "--perception",
        default="recorded",
        help="comma-separated: recorded (the file's perception/tracks), tracker, naive"
        " (re-run offline on the file's sensor frames); default: recorded",
    )
    parser.add_argument("--json", type=Path, help="also write the scores here as JSON")
    parser.add_argument(
        "--strict", action="store_true", help="fail on an undecodable record instead of skipping"
    )


def eval_tracking_main(ns: argparse.Namespace) -> int:
    names = [n.strip() for n in str(ns.perception).split(",") if n.strip()]
    unknown = [n for n in names if n not in PERCEPTION_CHOICES]
    if not names or unknown:
        print(
            f"telesocial eval-tracking: unknown perception {unknown or names!r};"
            f" known: {', '.join(PERCEPTION_CHOICES)}",
            file=sys.stderr,
        )
        return 2
    from schemas.errors import SchemaError
    from schemas.mcap_io import rejections_line

    try:
        recording = load_recording(ns.recording, strict=getattr(ns, "strict", False))
    except (OSError, ValueError, SchemaError) as exc:
        where = "" if str(ns.recording) in str(exc) else f"{ns.recording}: "
        print(f"telesocial eval-tracking: {where}{exc}", file=sys.stderr)
        return 2
    if not any(t.truth is not None for t in recording.ticks):
        print(f"telesocial eval-tracking: {ns.recording} has no sim/truth", file=sys.stderr)
        return 2
    if "recorded" in names and not any(t.tracks is not None for t in recording.ticks):
        print(
            f"telesocial eval-tracking: {ns.recording} has no perception/tracks"
            " (try --perception tracker,naive)",
            file=sys.stderr,
        )
        return 2
    scores = evaluate(recording, names)
    print(table(scores, str(ns.recording)))
    print(f"\n{SCORED_AGAINST}")
    if recording.metadata.get("perception") == "ground_truth" and "recorded" in names:
        print(GROUND_TRUTH_NOTE)
    print(f"\n{ns.recording}: {rejections_line(recording.rejected)}\n")
    result = {
        "recording": str(ns.recording),
        "gate_m": GATE,
        "scores": [s.as_dict() for s in scores],
        "rejected": recording.rejected,
    }
    print(_dumps(result))
    if ns.json is not None:
        ns.json.parent.mkdir(parents=True, exist_ok=True)
        ns.json.write_text(_dumps(result, indent=2) + "\n")
    return 0


def _dumps(data: Any, indent: int | None = None) -> str:
    """JSON with NaN as null (strict JSON has no NaN)."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(data), indent=indent)


# -- the acceptance run ---------------------------------------------------------

#: The issue's thresholds: (condition, metric, bound, at least).
ACCEPTANCE = {
    "default": (("MOTA", 0.85), ("IDF1", 0.80), ("target_accuracy", 0.95)),
    "fp2x": (("MOTA", 0.75),),
    "fp2x_clutter": (("MOTA", 0.75),),
}


def _conditions() -> dict[str, Any]:
    """The sim configs of the acceptance conditions.

    default: the default sensors. fp2x: twice the sensors' false-positive rate
    (`fp_rate`, laser and RGB-D). fp2x_clutter: that and twice the chance a
    furniture leg is mistaken for a person each frame (`laser.clutter_prob`),
    the laser's other source of false positives: not in the issue, a harder
    reading of "twice the false positives" kept for the record.
    """
    from services.sim.stepper import SimConfig
    from telesocial.config import with_overrides

    base = SimConfig()
    laser, rgbd = base.sensors.laser, base.sensors.rgbd
    twice = {"laser": {"fp_rate": 2 * laser.fp_rate}, "rgbd": {"fp_rate": 2 * rgbd.fp_rate}}
    clutter = {**twice, "laser": {**twice["laser"], "clutter_prob": 2 * laser.clutter_prob}}
    return {
        "default": base,
        "fp2x": with_overrides(base, {"sensors": twice}),
        "fp2x_clutter": with_overrides(base, {"sensors": clutter}),
    }


def _acceptance_run(
    condition: str, task: str, episodes: int, seed: int, work: Path
) -> tuple[str, dict[str, Any], list[Score]]:
    """One (condition, task): collect with the tracker in the loop, score it and the baseline."""
    from evaluation.collect import collect

    config = _conditions()[condition]
    steps = episodes * round(getattr(config.world.duration, task) / config.world.dt)
    path = work / f"tracking_{condition}_{task}_seed{seed}.mcap"
    started = time.perf_counter()
    summary = collect(
        task,  # type: ignore[arg-type]
        steps,
        seed,
        path,
        config=config,
        progress=False,
        perception="tracker",
    )
    collected = time.perf_counter() - started
    scores = evaluate(load_recording(path), ["recorded", "naive"])
    ours, naive = scores
    better = better_on_every_metric(ours, naive)
    checks = {
        f"{metric} >= {bound}": bool(ours.metrics[metric] >= bound)
        for metric, bound in ACCEPTANCE[condition]
    }
    if condition == "default":
        checks["better than naive on every metric"] = all(better.values())
    run = {
        "steps": summary.steps,
        "episodes": summary.episodes,
        "collect_s": round(collected, 1),
        "score_s": round(time.perf_counter() - started - collected, 1),
        "recording": str(path),
        "scores": [s.as_dict() for s in scores],
        "better_than_naive": better,
        "checks": checks,
    }
    return f"{condition}/{task}", run, scores


def acceptance(
    episodes: int,
    seed: int,
    out_dir: Path,
    tasks: Sequence[str],
    work: Path,
    jobs: int = 1,
    conditions: Sequence[str] = ("default", "fp2x"),
    command: str = "python -m evaluation.tracking_eval",
) -> dict[str, Any]:
    """Collect `episodes` episodes per task and condition with the tracker; score both.
    `command` is the command line the results files record."""
    from concurrent.futures import ProcessPoolExecutor

    from telesocial.provenance import made, markdown_block

    record = made(command)
    results: dict[str, Any] = {
        **record,
        "episodes": episodes,
        "seed": seed,
        "gate_m": GATE,
        "runs": {},
    }
    markdown = [
        f"# Tracking acceptance: {episodes} episodes per task, seed {seed}",
        "",
        markdown_block(record),
    ]
    work.mkdir(parents=True, exist_ok=True)
    known = _conditions()
    unknown = [c for c in conditions if c not in known]
    if unknown:
        raise ValueError(f"unknown conditions {unknown}; known: {', '.join(known)}")
    todo = [(c, t) for c in conditions for t in tasks]
    args = [(c, t, episodes, seed, work) for c, t in todo]
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as pool:
            done = list(pool.map(_acceptance_run, *zip(*args, strict=True)))
    else:
        done = [_acceptance_run(*a) for a in args]
    for key, run, scores in done:
        results["runs"][key] = run
        title = f"{key}: {run['episodes']} episodes, {run['steps']} steps"
        verdicts = [f"- {c}: {'PASS' if ok else 'FAIL'}" for c, ok in run["checks"].items()]
        markdown += [table(scores, title), "", *verdicts, ""]
        print(table(scores, title), "", *verdicts, "", sep="\n", flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = "acceptance" if list(conditions) == ["default", "fp2x"] else "_".join(conditions)
    (out_dir / f"{name}.json").write_text(_dumps(results, indent=2) + "\n")
    (out_dir / f"{name}.md").write_text("\n".join(markdown))
    return results


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="The tracking acceptance run (see the docstring)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tasks", default="group,follow")
    parser.add_argument("--out", type=Path, default=Path("results/tracking"))
    parser.add_argument(
        "--work", type=Path, default=Path("/tmp/telesocial-tracking"), help="where the MCAPs go"
    )
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel processes")
    parser.add_argument(
        "--conditions",
        default="default,fp2x",
        help="comma-separated: default, fp2x (the issue's), fp2x_clutter (also 2x furniture legs)",
    )
    ns = parser.parse_args(argv)
    tasks = [t for t in ns.tasks.split(",") if t]
    conditions = [c for c in ns.conditions.split(",") if c]
    from telesocial.provenance import command_line

    command = command_line(argv, "python -m evaluation.tracking_eval")
    results = acceptance(
        ns.episodes, ns.seed, ns.out, tasks, ns.work, ns.jobs, conditions, command=command
    )
    ok = all(all(run["checks"].values()) for run in results["runs"].values())
    name = "acceptance" if conditions == ["default", "fp2x"] else "_".join(conditions)
    print(f"acceptance: {'PASS' if ok else 'FAIL'}; results in {ns.out}/{name}.md")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
