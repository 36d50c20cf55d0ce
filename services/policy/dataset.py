"""Demonstration datasets from MCAP: what perception saw, paired with what the pilot did.

A sample is one `perception/tracks` message (the policy's input, one per policy
tick) and the label is the `pilot/cmd_vel` nearest to it in log time, within
`max_gap` seconds; a tracks message with no pilot command that close (the pilot
was not driving, a gap in the recording) is dropped and counted. Log time, not
header stamps: both channels were logged on the same clock (the recorder's, or
sim time in a lockstep collection, where a tick's tracks and pilot command have
the same time), while header stamps come from whichever host produced them.

Episodes come from `trial/event` messages (`episode_start` / `episode_end`,
`data.episode`): a sample belongs to the episode whose [start, end) holds its
time; between episodes nothing is kept. A file without episode events is one
episode. Where the pilot did not label some ticks of an episode (it drove only
now and then: a takeover, a correction round), the labelled runs are sequences
of their own, keyed `<file>#<episode>/s<k>` after the first. Episodes are kept
whole and split by episode (`split_episodes`), so a test episode never lends a
single step to training.

Only `perception/tracks`, `pilot/cmd_vel` and `trial/event` are read, so a
dataset collected with ground-truth tracks, with the Kalman tracker, or
recorded live loads alike. A record that does not decode (garbage a client
put on the wire, which the recorder keeps as it came) is skipped and counted
per topic (`DatasetFile.rejected`) unless `errors="raise"` (`--strict`).
"""

from __future__ import annotations

import hashlib
import itertools
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from schemas.mcap_io import OnError, read_by_topic
from schemas.messages import Tracks, TrialEvent, Twist
from services.policy.artifact import file_sha256
from services.policy.train_config import SPLIT_UNITS
from telesocial.config import ConfigError

TRACKS = "perception/tracks"
PILOT = "pilot/cmd_vel"
EVENTS = "trial/event"

#: What a split holds out: whole episodes (ours), or samples at random (the paper's "20 %
#: of the data": each sample a 20-step window, whose neighbours land in training).
SplitUnit = Literal["episodes", "windows"]

#: Default pairing window (s): half a 10 Hz tick would be 0.05 s; live jitter of a
#: few tens of ms must not drop samples, and a full tick (0.1 s) is still "this tick".
DEFAULT_MAX_GAP = 0.1


@dataclass(frozen=True, eq=False)
class Episode:
    """One whole episode: T samples in log-time order."""

    #: Unique in a dataset: "<file name>#<episode>" (a second run of the same number: ".2").
    key: str
    source: str
    episode: int
    stamps: np.ndarray  # (T,) float64, log time (s)
    tracks: tuple[Tracks, ...]
    actions: np.ndarray  # (T, 2) float32: the pilot's (v, ω)
    #: (T,) bool: the steps that are samples of the part this episode was selected for
    #: (a split by windows, `split_windows`); None: every step. The other steps are
    #: still inputs (a recurrent policy runs through them), never labels.
    mask: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.tracks)

    @property
    def samples(self) -> np.ndarray:
        """(T,) bool: the steps whose labels belong to this part."""
        return np.ones(len(self), dtype=bool) if self.mask is None else self.mask

    @property
    def labelled(self) -> np.ndarray:
        """(n, 2): the actions of `samples` only."""
        return self.actions if self.mask is None else self.actions[self.mask]

    def with_mask(self, mask: np.ndarray | None) -> Episode:
        return Episode(
            self.key, self.source, self.episode, self.stamps, self.tracks, self.actions, mask
        )


@dataclass(frozen=True)
class DatasetFile:
    name: str
    path: str
    sha256: str
    samples: int
    episodes: int
    #: Tracks messages with no pilot command within max_gap, or outside every episode.
    dropped: int
    #: From the file's "telesocial" metadata ("" when it has none, e.g. a live recording).
    task: str = ""
    perception: str = ""
    #: The command line that recorded the file and the source revision it ran ("" if unknown).
    command: str = ""
    source_revision: str = ""
    #: The run seed of the file's episodes (from its metadata; "" if unknown): a
    #: closed-loop trial refuses to judge a policy on the episodes it learned from.
    seed: str = ""
    #: Undecodable records skipped, per topic.
    rejected: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "sha256": self.sha256,
            "samples": self.samples,
            "episodes": self.episodes,
            "dropped": self.dropped,
            "task": self.task,
            "perception": self.perception,
            "command": self.command,
            "source_revision": self.source_revision,
            "seed": self.seed,
            "rejected": dict(self.rejected),
        }


@dataclass(frozen=True)
class Dataset:
    episodes: tuple[Episode, ...]
    files: tuple[DatasetFile, ...]
    #: SHA-256 over the files' names and contents, in the order given.
    hash: str
    max_gap: float = DEFAULT_MAX_GAP
    _index: dict[str, Episode] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._index.update({e.key: e for e in self.episodes})

    @property
    def steps(self) -> int:
        return sum(len(e) for e in self.episodes)

    @property
    def keys(self) -> list[str]:
        return [e.key for e in self.episodes]

    def select(self, keys: Iterable[str]) -> list[Episode]:
        """The episodes of `keys`, in that order; KeyError naming an unknown key."""
        out = []
        for key in keys:
            if key not in self._index:
                raise KeyError(f"episode {key!r} is not in this dataset")
            out.append(self._index[key])
        return out

    @property
    def rejected(self) -> Counter[str]:
        """Undecodable records skipped in all files, per topic."""
        total: Counter[str] = Counter()
        for info in self.files:
            total.update(info.rejected)
        return total

    def describe(self) -> dict[str, Any]:
        return {
            "hash": self.hash,
            "steps": self.steps,
            "episodes": len(self.episodes),
            "max_gap": self.max_gap,
            "files": [f.as_dict() for f in self.files],
        }


def _intervals(events: Sequence[tuple[float, TrialEvent]]) -> list[tuple[int, float, float]]:
    """(episode, start, end) from episode_start / episode_end events, end exclusive."""
    out: list[tuple[int, float, float]] = []
    open_: tuple[int, float] | None = None
    for t, event in events:
        if event.kind == "episode_start":
            if open_ is not None:  # no end logged: the next start closes it
                out.append((open_[0], open_[1], t))
            number = event.data.get("episode", len(out))
            open_ = (int(number) if isinstance(number, int | float) else len(out), t)
        elif event.kind == "episode_end" and open_ is not None:
            out.append((open_[0], open_[1], t))
            open_ = None
    if open_ is not None:
        out.append((open_[0], open_[1], math.inf))
    return out


def _pair(track_times: np.ndarray, pilot_times: np.ndarray, max_gap: float) -> np.ndarray:
    """Index into pilot_times of the command nearest each track time, -1 if none within max_gap.

    On a tie the earlier command wins (the one the pilot had already given).
    """
    if len(pilot_times) == 0:
        return np.full(len(track_times), -1, dtype=np.int64)
    right = np.searchsorted(pilot_times, track_times, side="left").clip(0, len(pilot_times) - 1)
    left = (right - 1).clip(0, None)
    d_left = np.abs(track_times - pilot_times[left])
    d_right = np.abs(pilot_times[right] - track_times)
    best = np.where(d_left <= d_right, left, right)
    gap = np.minimum(d_left, d_right)
    return np.where(gap <= max_gap + 1e-9, best, -1)


def _segments(rows: list[int]) -> list[list[int]]:
    """`rows` (ascending track indices) cut where a track between them has no label.

    A pilot who takes over now and then (a correction round, a live trial) labels
    runs of ticks; each run is a sequence of its own, never joined to the next
    across the ticks the pilot did not drive (a recurrent policy would learn a jump).
    """
    out: list[list[int]] = [[rows[0]]]
    for previous, row in itertools.pairwise(rows):
        if row == previous + 1:
            out[-1].append(row)
        else:
            out.append([row])
    return out


def file_metadata(path: str | Path) -> dict[str, str]:
    """The file's first "telesocial" metadata record (task, seed, perception, ...), or {}."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    from schemas.mcap_io import METADATA_NAME

    try:
        with open(path, "rb") as f:
            for record in make_reader(f).iter_metadata():
                if record.name == METADATA_NAME:
                    return dict(record.metadata)
    except (McapError, OSError, ValueError, EOFError):
        pass  # a torn recording: read_by_topic scans it, without its metadata
    return {}


def load_file(
    path: str | Path,
    *,
    max_gap: float = DEFAULT_MAX_GAP,
    robot: str | None = None,
    errors: OnError = "skip",
) -> tuple[list[Episode], DatasetFile]:
    """The episodes of one MCAP file (see the module docstring)."""
    path = Path(path)
    by_topic = read_by_topic(path, [TRACKS, PILOT, EVENTS], robot=robot, errors=errors)
    tracks = [(r.log_time, r.message) for r in by_topic.get(TRACKS, [])]
    pilot = [(r.log_time, r.message) for r in by_topic.get(PILOT, [])]
    events = [(r.log_time, r.message) for r in by_topic.get(EVENTS, [])]
    if not tracks:
        raise ValueError(f"{path}: no {TRACKS} messages")
    if not pilot:
        raise ValueError(f"{path}: no {PILOT} messages (not a demonstration)")
    track_times = np.array([t for t, _ in tracks], dtype=np.float64)
    pilot_times = np.array([t for t, _ in pilot], dtype=np.float64)
    pilot_actions = np.array(
        [(m.v, m.omega) for _, m in pilot if isinstance(m, Twist)], dtype=np.float32
    )
    match = _pair(track_times, pilot_times, max_gap)
    intervals = _intervals([(t, e) for t, e in events if isinstance(e, TrialEvent)])
    if not intervals:
        intervals = [(0, -math.inf, math.inf)]
    episodes: list[Episode] = []
    used: dict[int, int] = {}
    kept = 0
    for number, start, end in intervals:
        lo = int(np.searchsorted(track_times, start, side="left"))
        hi = int(np.searchsorted(track_times, end, side="left"))
        rows = [i for i in range(lo, hi) if match[i] >= 0]
        if not rows:
            continue
        used[number] = used.get(number, 0) + 1
        key = f"{path.name}#{number}" + (f".{used[number]}" if used[number] > 1 else "")
        for j, segment in enumerate(_segments(rows)):
            index = np.array(segment, dtype=np.int64)
            episodes.append(
                Episode(
                    key=key if j == 0 else f"{key}/s{j}",
                    source=path.name,
                    episode=number,
                    stamps=track_times[index],
                    tracks=tuple(tracks[i][1] for i in segment),  # type: ignore[misc]
                    actions=pilot_actions[match[index]],
                )
            )
        kept += len(rows)
    info = DatasetFile(
        name=path.name,
        path=str(path),
        sha256=file_sha256(path),
        samples=kept,
        episodes=len(episodes),
        dropped=len(tracks) - kept,
        task=(meta := file_metadata(path)).get("task", ""),
        perception=meta.get("perception", ""),
        command=meta.get("command", ""),
        source_revision=meta.get("source_revision", ""),
        seed=meta.get("seed", ""),
        rejected=dict(sorted(by_topic.rejected_by_topic.items())),
    )
    return episodes, info


def load_dataset(
    paths: Sequence[str | Path],
    *,
    max_gap: float = DEFAULT_MAX_GAP,
    robot: str | None = None,
    errors: OnError = "skip",
) -> Dataset:
    """Every episode of `paths`; ValueError for a file with no usable samples."""
    if not paths:
        raise ValueError("no dataset files given")
    if not max_gap > 0:
        raise ConfigError("max_gap", f"must be > 0, got {max_gap!r}")
    episodes: list[Episode] = []
    files: list[DatasetFile] = []
    names: set[str] = set()
    for path in paths:
        eps, info = load_file(path, max_gap=max_gap, robot=robot, errors=errors)
        if info.name in names:
            raise ValueError(f"two dataset files are named {info.name}: episode keys would clash")
        names.add(info.name)
        if not eps:
            raise ValueError(f"{path}: no tracks message has a pilot command within {max_gap} s")
        episodes.extend(eps)
        files.append(info)
    digest = hashlib.sha256()
    for info in files:
        digest.update(f"{info.name}:{info.sha256}\n".encode())
    return Dataset(tuple(episodes), tuple(files), digest.hexdigest(), max_gap)


@dataclass(frozen=True)
class Split:
    """Episode keys of each part. Test is `test_fraction` of all episodes; validation
    (for early stopping only) is `val_fraction` of the rest; train is what is left."""

    seed: int
    test_fraction: float
    val_fraction: float
    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]
    #: "episodes": whole episodes per part. "windows": every episode in every part,
    #: each step (a window's last step: a sample) drawn for one part (`split_windows`).
    unit: SplitUnit = "episodes"

    def episodes(self, dataset: Dataset, part: str) -> list[Episode]:
        """The episodes of `part` ("train", "val" or "test"), masked to its samples."""
        if part not in ("train", "val", "test"):
            raise ValueError(f"no split part {part!r}")
        chosen = dataset.select(getattr(self, part))
        if self.unit == "episodes":
            return chosen
        return [e.with_mask(window_part(e.key, len(e), self)[part]) for e in chosen]

    def steps(self, dataset: Dataset, part: str) -> int:
        return int(sum(e.samples.sum() for e in self.episodes(dataset, part)))

    def as_dict(self) -> dict[str, Any]:
        return {
            "unit": self.unit,
            "seed": self.seed,
            "test_fraction": self.test_fraction,
            "val_fraction": self.val_fraction,
            "train": list(self.train),
            "val": list(self.val),
            "test": list(self.test),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Split:
        return cls(
            seed=int(data["seed"]),
            test_fraction=float(data["test_fraction"]),
            val_fraction=float(data["val_fraction"]),
            train=tuple(data["train"]),
            val=tuple(data["val"]),
            test=tuple(data["test"]),
            unit=data.get("unit", "episodes"),
        )


def split_episodes(
    keys: Sequence[str],
    *,
    test_fraction: float = 0.2,
    val_fraction: float = 0.1,
    seed: int = 0,
) -> Split:
    """A seeded split by whole episodes; the same keys and seed give the same split.

    Keys are sorted first, so the split depends on which episodes there are, not on
    the order the files were given in.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ConfigError("test_fraction", f"must be in (0, 1), got {test_fraction!r}")
    if not 0.0 <= val_fraction < 1.0:
        raise ConfigError("val_fraction", f"must be in [0, 1), got {val_fraction!r}")
    if len(set(keys)) != len(keys):
        raise ValueError("episode keys are not unique")
    ordered = sorted(keys)
    n = len(ordered)
    n_test = max(1, round(test_fraction * n))
    if n - n_test < 1:
        raise ValueError(f"{n} episode(s): need at least 2 to split off a test set")
    rng = np.random.default_rng(seed)
    order = [ordered[i] for i in rng.permutation(n)]
    test, rest = order[:n_test], order[n_test:]
    n_val = max(1, round(val_fraction * len(rest))) if val_fraction > 0 and len(rest) > 1 else 0
    val, train = rest[:n_val], rest[n_val:]
    return Split(
        seed=seed,
        test_fraction=test_fraction,
        val_fraction=val_fraction,
        train=tuple(sorted(train)),
        val=tuple(sorted(val)),
        test=tuple(sorted(test)),
    )


def split_windows(
    keys: Sequence[str],
    *,
    test_fraction: float = 0.2,
    val_fraction: float = 0.1,
    seed: int = 0,
) -> Split:
    """The paper's reading of "20 % of the data": every sample drawn at random.

    Every episode is in every part; `window_part` draws, for each step of an episode,
    the part its sample (the window ending there) belongs to. The inputs are shared:
    a test sample's window overlaps its neighbours', which are training samples 70 %
    of the time. That overlap is the leak `telesocial table1 --split` measures.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ConfigError("test_fraction", f"must be in (0, 1), got {test_fraction!r}")
    if not 0.0 < val_fraction < 1.0:
        raise ConfigError("val_fraction", f"must be in (0, 1) for windows, got {val_fraction!r}")
    if len(set(keys)) != len(keys):
        raise ValueError("episode keys are not unique")
    if not keys:
        raise ValueError("no episodes to split")
    every = tuple(sorted(keys))
    return Split(seed, test_fraction, val_fraction, every, every, every, unit="windows")


def window_part(key: str, length: int, split: Split) -> dict[str, np.ndarray]:
    """Per-part (T,) masks of one episode's samples under a windows split: a function
    of the seed and the episode's key only (not of the other episodes, nor their order)."""
    import zlib

    rng = np.random.default_rng([split.seed, zlib.crc32(key.encode())])
    u = rng.random(length)
    test = u < split.test_fraction
    val = ~test & (u < split.test_fraction + split.val_fraction * (1 - split.test_fraction))
    return {"train": ~test & ~val, "val": val, "test": test}


def make_split(
    unit: SplitUnit,
    keys: Sequence[str],
    *,
    test_fraction: float = 0.2,
    val_fraction: float = 0.1,
    seed: int = 0,
) -> Split:
    """`split_episodes` or `split_windows`, by `unit`."""
    if unit == "episodes":
        return split_episodes(
            keys, test_fraction=test_fraction, val_fraction=val_fraction, seed=seed
        )
    if unit == "windows":
        return split_windows(
            keys, test_fraction=test_fraction, val_fraction=val_fraction, seed=seed
        )
    raise ConfigError("split", f"must be one of {', '.join(SPLIT_UNITS)}, got {unit!r}")
