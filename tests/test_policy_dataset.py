"""Demonstration datasets from MCAP: pairing by time, whole episodes, the split by episode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.codec import encode
from schemas.mcap_io import McapWriter, read_by_topic
from schemas.messages import Header, Tracks, TrialEvent, Twist
from services.perception.tracks import make_track
from services.policy.dataset import Episode, load_dataset, split_episodes
from telesocial.config import ConfigError
from tests.helpers import collect_short_episodes


@pytest.fixture(scope="module")
def follow_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """500 real lockstep steps of the follow task in 10 s episodes: 5 episodes."""
    return collect_short_episodes(
        tmp_path_factory.mktemp("dataset") / "follow.mcap", "follow", 500, 11, 10.0
    )


def test_a_collected_file_pairs_every_tick(follow_mcap: Path) -> None:
    dataset = load_dataset([follow_mcap])
    raw = read_by_topic(follow_mcap, ["perception/tracks", "pilot/cmd_vel"])
    assert dataset.steps == len(raw["perception/tracks"]) == 500
    assert [e.key for e in dataset.episodes] == [f"follow.mcap#{i}" for i in range(5)]
    assert [len(e) for e in dataset.episodes] == [100] * 5
    pilot = {r.log_time: (r.message.v, r.message.omega) for r in raw["pilot/cmd_vel"]}
    for episode in dataset.episodes:
        assert np.all(np.diff(episode.stamps) > 0)
        for stamp, tracks, action in zip(
            episode.stamps, episode.tracks, episode.actions, strict=True
        ):
            assert tracks.header.stamp == pytest.approx(stamp)
            np.testing.assert_allclose(action, pilot[stamp], rtol=0, atol=1e-6)
    info = dataset.files[0]
    assert (info.task, info.perception, info.dropped) == ("follow", "ground_truth", 0)
    assert len(info.sha256) == 64 and len(dataset.hash) == 64


def _synthetic(path: Path, pilot_offset: float, pilot_gap: tuple[float, float] | None) -> None:
    """Tracks at 10 Hz for 3 s; pilot commands `pilot_offset` s later, none in
    `pilot_gap`; episode 4 from 0.0 to 1.0 s, episode 5 from 1.5 s to the end."""

    def event(t: float, kind: str, episode: int) -> TrialEvent:
        return TrialEvent(header=Header(stamp=t), kind=kind, data={"episode": episode})

    with McapWriter(path) as w:
        w.write("trial/event", event(0.0, "episode_start", 4))
        for i in range(30):
            t = round(i * 0.1, 3)
            if t == 1.0:
                w.write("trial/event", event(1.0, "episode_end", 4))
            if t == 1.5:
                w.write("trial/event", event(1.5, "episode_start", 5))
            track = make_track(1, 2.0, 0.0, 0.0, 0.0, 1.0, t, True)
            w.write("perception/tracks", Tracks(header=Header(stamp=t), tracks=[track]))
            tp = t + pilot_offset
            if pilot_gap is None or not pilot_gap[0] <= tp <= pilot_gap[1]:
                twist = Twist(header=Header(stamp=tp), v=t, omega=-t, source="pilot")
                w.write("pilot/cmd_vel", twist)


def test_pairing_by_nearest_log_time_within_the_gap(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    _synthetic(path, pilot_offset=0.03, pilot_gap=(2.1, 2.45))
    dataset = load_dataset([path])
    first, second, third = dataset.episodes
    assert (first.key, first.episode, second.key) == ("live.mcap#4", 4, "live.mcap#5")
    # Episode 4 is [0, 1.0): ten ticks; 1.0-1.4 belong to no episode.
    np.testing.assert_allclose(first.stamps, np.arange(10) / 10)
    # No command from 2.13 to 2.43 s: tick 2.1 still has 2.03 within 0.1 s, ticks
    # 2.2-2.4 have none (the nearest, 2.03 or 2.53, is 0.13 s or more away). The
    # labelled runs either side of the gap are sequences of their own (no jump).
    assert (third.key, third.episode) == ("live.mcap#5/s1", 5)
    kept = [round(t, 1) for t in (*second.stamps, *third.stamps)]
    assert kept == [1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.1, 2.5, 2.6, 2.7, 2.8, 2.9]
    assert len(second) == 7 and len(third) == 5
    # Labels are the nearest command (its v is the time of the tick it followed).
    expected = [1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.0, 2.5, 2.6, 2.7, 2.8, 2.9]
    actions = np.concatenate([second.actions, third.actions])
    np.testing.assert_allclose(actions[:, 0], expected, atol=1e-6)
    np.testing.assert_allclose(actions[:, 1], [-v for v in expected], atol=1e-6)
    assert dataset.files[0].dropped == 30 - 10 - 12
    # A tighter window drops everything: no tick has a command within 0.01 s.
    with pytest.raises(ValueError, match="no tracks message has a pilot command"):
        load_dataset([path], max_gap=0.01)
    with pytest.raises(ConfigError, match="max_gap"):
        load_dataset([path], max_gap=0.0)


def test_a_file_without_episode_events_is_one_episode(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    with McapWriter(path) as w:
        for i in range(5):
            w.write("perception/tracks", Tracks(header=Header(stamp=i * 0.1)))
            w.write(
                "pilot/cmd_vel",
                Twist(header=Header(stamp=i * 0.1), v=0.1, omega=0.0, source="pilot"),
            )
    (episode,) = load_dataset([path]).episodes
    assert (episode.key, len(episode)) == ("plain.mcap#0", 5)


def test_files_that_are_not_demonstrations(tmp_path: Path, follow_mcap: Path) -> None:
    path = tmp_path / "no-pilot.mcap"
    with McapWriter(path) as w:
        w.write("perception/tracks", Tracks(header=Header(stamp=0.0)))
    with pytest.raises(ValueError, match="pilot/cmd_vel"):
        load_dataset([path])
    with pytest.raises(ValueError, match="no dataset files"):
        load_dataset([])
    with pytest.raises(ValueError, match=r"named follow\.mcap"):
        load_dataset([follow_mcap, follow_mcap])


def test_the_split_is_by_whole_episode_seeded_and_leak_free(follow_mcap: Path) -> None:
    dataset = load_dataset([follow_mcap])
    keys = [f"f{i}.mcap#{j}" for i in range(3) for j in range(20)]
    split = split_episodes(keys, test_fraction=0.2, val_fraction=0.1, seed=5)
    assert len(split.test) == 12 and len(split.val) == 5 and len(split.train) == 43
    parts = [set(split.train), set(split.val), set(split.test)]
    assert set.union(*parts) == set(keys)
    assert sum(map(len, parts)) == len(keys)  # disjoint
    assert split == split_episodes(list(reversed(keys)), seed=5)  # order does not matter
    assert split.test != split_episodes(keys, seed=6).test
    assert split_episodes(keys, seed=5).as_dict() == split.as_dict()
    # On real data: the selections are the split's episodes, every step is in exactly
    # one of them, and no test step's content (frame and label) is in training.
    real = split_episodes(dataset.keys, seed=0)
    train = dataset.select(real.train + real.val)
    test = dataset.select(real.test)
    assert len(test) == 1 and len(train) == 4
    assert [e.key for e in test] == list(real.test)
    assert sorted(e.key for e in train) == sorted([*real.train, *real.val])
    assert sum(len(e) for e in (*train, *test)) == sum(len(e) for e in dataset.episodes)

    def steps(episodes: list[Episode]) -> set[bytes]:
        return {
            encode(t) + a.tobytes()
            for e in episodes
            for t, a in zip(e.tracks, e.actions, strict=True)
        }

    assert steps(train) and steps(test) and not steps(train) & steps(test)
    with pytest.raises(ValueError, match="at least 2"):
        split_episodes(["only#0"])
    with pytest.raises(ConfigError, match="test_fraction"):
        split_episodes(keys, test_fraction=1.0)
    with pytest.raises(KeyError, match="nope"):
        dataset.select(["nope"])


def test_training_records_the_split_it_used(follow_mcap: Path) -> None:
    from services.policy.train import train_policy
    from services.policy.train_config import TrainConfig

    dataset = load_dataset([follow_mcap])
    result = train_policy(
        "gbr",
        "follow",
        dataset,
        None,
        settings=TrainConfig(seed=3),
        config={"n_estimators": 3},
        log=lambda _line: None,
    )
    recorded = result.manifest["split"]
    assert recorded == split_episodes(dataset.keys, seed=3).as_dict()
    steps = {
        part: sum(len(e) for e in dataset.select(recorded[part]))
        for part in recorded
        if part in ("train", "val", "test")
    }
    for part, n in steps.items():
        assert result.metrics[part]["steps"] == n


def test_training_needs_a_validation_episode(tmp_path: Path) -> None:
    from services.policy.train import train_policy

    path = tmp_path / "two.mcap"
    _synthetic(path, pilot_offset=0.0, pilot_gap=None)  # two episodes: one test, one train
    with pytest.raises(ValueError, match="validation"):
        train_policy("gbr", "group", [path], None, log=lambda _line: None)
