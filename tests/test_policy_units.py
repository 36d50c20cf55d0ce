"""The parts under the policies: painting, features, TBPTT sequences, nets, packed trees."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from schemas.messages import Header, Tracks
from services.perception.tracks import make_track
from services.policy.features import people_features, stack_history
from services.policy.gbr import PackedTrees
from services.policy.nets import ConvStack, RecurrentHead, max_pool2
from services.policy.painting import PERSON, TARGET, PaintConfig, Painter
from services.policy.train_config import TrainConfig
from services.policy.training import tbptt_sequences, windowed_sequences
from telesocial.config import ConfigError


def tracks(*people: tuple[float, float, float, float, bool]) -> Tracks:
    return Tracks(
        header=Header(stamp=0.0),
        tracks=[
            make_track(i, x, y, vx, vy, 1.0, 0.0, target)
            for i, (x, y, vx, vy, target) in enumerate(people)
        ],
    )


# --- painting


def test_painting_is_ternary_and_oriented() -> None:
    painter = Painter(PaintConfig(size=64))  # 0.125 m a pixel over ±4 m
    img = painter.paint(tracks((2.0, 0.0, 0.0, 0.0, True), (0.0, 2.0, 0.0, 0.0, False)))
    assert img.dtype == np.uint8 and img.shape == (64, 64)
    assert set(np.unique(img)) == {0, PERSON, TARGET}
    rows, cols = np.nonzero(img == TARGET)
    # 2 m ahead: 16 px above the centre (row 32 - 16), centred on the middle columns.
    assert rows.mean() == pytest.approx(15.5, abs=0.6) and cols.mean() == pytest.approx(
        31.5, abs=0.6
    )
    rows, cols = np.nonzero(img == PERSON)
    # 2 m to the left: the left of the image, on the centre row.
    assert rows.mean() == pytest.approx(31.5, abs=0.6) and cols.mean() == pytest.approx(
        15.5, abs=0.6
    )
    # A disc of 0.2 m radius: about pi (1.6 px)² pixels.
    assert 5 <= (img == TARGET).sum() <= 14
    assert not painter.paint(tracks((9.0, 0.0, 0.0, 0.0, True))).any()  # outside: nothing


def test_velocity_lines_are_as_long_as_the_speed() -> None:
    painter = Painter(PaintConfig(size=64, velocity_scale=1.0))

    def extent(vx: float) -> int:
        img = painter.paint(tracks((0.0, 0.0, vx, 0.0, False)))
        rows = np.nonzero(img.any(axis=1))[0]
        return int(rows.max() - rows.min())

    still, slow, fast = extent(0.0), extent(0.5), extent(1.0)
    assert still <= 3  # a disc ~3 px across
    # The line starts at the centre: it reaches past the disc by its length less a radius.
    assert slow == pytest.approx(still / 2 + 0.5 / 0.125, abs=1.5)
    assert fast - slow == pytest.approx(0.5 / 0.125, abs=1)
    # The line points the way the person walks: forward is up.
    img = painter.paint(tracks((0.0, 0.0, 1.0, 0.0, False)))
    assert np.nonzero(img)[0].min() < 31 - 4


def test_the_target_wins_where_people_overlap() -> None:
    img = Painter().paint(tracks((1.0, 0.05, 0.0, 0.0, True), (1.0, 0.0, 0.0, 0.0, False)))
    centre_row, centre_col = 32 - 8 - 1, 31  # x = 1 m, y ≈ 0
    assert img[centre_row : centre_row + 2, centre_col : centre_col + 2].max() == TARGET
    assert (img == TARGET).sum() > (img == PERSON).sum()


def test_paint_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="size"):
        PaintConfig(size=2)
    with pytest.raises(ConfigError, match="x_max"):
        PaintConfig(x_min=1.0, x_max=1.0)
    with pytest.raises(ConfigError, match="person_radius"):
        PaintConfig(person_radius=0.0)


# --- features


def test_features_put_the_target_first_then_the_closest() -> None:
    f = people_features(
        tracks(
            (3.0, 0.0, 0.0, 0.0, False),
            (1.0, 1.0, 0.0, 0.0, False),
            (4.0, 0.0, 1.0, 0.0, True),
            (2.0, 0.0, 0.0, 0.0, False),
            (0.5, 0.0, 0.0, 0.0, False),
        ),
        k=4,
    ).reshape(4, 6)
    assert f[0, 0] == pytest.approx(4.0) and f[0, 4] == 1.0  # the target, though farthest
    assert f[0, 2] == pytest.approx(1.0)  # walking straight away: rho_dot = 1
    np.testing.assert_allclose(f[1:, 0], [0.5, math.sqrt(2), 2.0], rtol=1e-6)  # then closest
    assert f[1:, 4].sum() == 0 and (f[:, 5] == 1).all()
    assert f[1, 1] == 0.0 and f[2, 1] == pytest.approx(math.pi / 4)
    empty = people_features(tracks((1.0, 0.0, 0.0, 0.0, False)), k=4).reshape(4, 6)
    assert empty[0, 5] == 1 and not empty[1:].any()  # missing people: all zero, invalid


def test_history_stacks_oldest_first_with_empty_past() -> None:
    frames = np.arange(1, 13, dtype=np.float32).reshape(4, 3)  # 4 steps of 3 features
    stacked = stack_history(frames, 3)
    assert stacked.shape == (4, 9)
    np.testing.assert_array_equal(stacked[0], [0, 0, 0, 0, 0, 0, 1, 2, 3])
    np.testing.assert_array_equal(stacked[3], [4, 5, 6, 7, 8, 9, 10, 11, 12])


# --- training sequences


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tbptt_sequences_cover_every_step_once_with_burn_in(seed: int) -> None:
    lengths = [7, 40, 133, 61]
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    history, seq_len = 20, 30
    index, mask = tbptt_sequences(lengths, offsets, history, seq_len, np.random.default_rng(seed))
    pad = sum(lengths)
    assert index.shape[1] == mask.shape[1] == history + seq_len
    counts = np.bincount(index[mask], minlength=pad + 1)
    assert (counts[:pad] == 1).all() and counts[pad] == 0  # each step's loss exactly once
    for row, m in zip(index, mask, strict=True):
        real = row[row != pad]
        assert (np.diff(real) == 1).all()  # contiguous, within one episode
        episode = np.searchsorted(offsets, real[0], side="right") - 1
        start = real[0] - offsets[episode]
        first_loss = int(np.argmax(m))
        # Either the episode's own start (the state a reset gives), or a burn-in of
        # exactly `history` steps before the first loss.
        assert start == 0 or first_loss == history
        assert (row[m] != pad).all()


def test_windowed_sequences_are_the_papers_windows() -> None:
    lengths = [25, 21]
    offsets = np.array([0, 25])
    index, mask = windowed_sequences(lengths, offsets, 20)
    assert index.shape == (6 + 2, 20)
    np.testing.assert_array_equal(index[0], np.arange(20))
    np.testing.assert_array_equal(index[-1], np.arange(26, 46))
    assert mask[:, -1].all() and not mask[:, :-1].any()


def test_train_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="epochs"):
        TrainConfig(epochs=0)
    with pytest.raises(ConfigError, match="mode"):
        TrainConfig(mode="both")  # type: ignore[arg-type]


# --- nets


def test_max_pool2_is_max_pool2d() -> None:
    x = torch.randn(3, 4, 9, 12)
    assert torch.equal(max_pool2(x), F.max_pool2d(x, 2))


def test_the_single_frame_conv_path_is_the_batch_path() -> None:
    torch.manual_seed(0)
    stack = ConvStack(32)
    frames = torch.randint(0, 3, (5, 1, 32, 32)).float() * 0.5
    with torch.no_grad():
        batch = stack(frames)
        one = torch.cat([stack.forward_one(f[None]) for f in frames])
        torch.testing.assert_close(one, batch, rtol=0, atol=1e-6)
        stack.convs[0].weight.add_(1.0)  # new weights: the single-frame copy follows
        torch.testing.assert_close(
            stack.forward_one(frames[:1]), stack(frames[:1]), atol=1e-5, rtol=0
        )


@pytest.mark.parametrize("size", [32, 30])  # 32: the sparse front; 30 (not 4k): oneDNN
def test_the_serving_batch_conv_paths_are_the_batch_path(size: int) -> None:
    # Several frames at once (a closed-loop batch of episodes): dense random frames,
    # and mostly-empty ones as painted, with people at the edges and corners.
    torch.manual_seed(0)
    stack = ConvStack(size)
    dense = torch.randint(0, 3, (4, 1, size, size)).float() * 0.5
    sparse = torch.zeros(5, 1, size, size)
    sparse[0, 0, 0, 0] = sparse[1, 0, -1, -1] = sparse[2, 0, 0, -1] = 1.0
    sparse[3, 0, 10:13, 5:8] = 0.5
    sparse[3, 0, 11, 6] = 1.0
    for frames in (dense, sparse, torch.zeros(2, 1, size, size)):
        with torch.inference_mode():
            torch.testing.assert_close(stack.forward_one(frames), stack(frames), rtol=0, atol=1e-6)
    with torch.no_grad():
        stack.convs[1].weight.add_(1.0)  # new weights: the serving copies follow
        torch.testing.assert_close(stack.forward_one(dense), stack(dense), rtol=0, atol=1e-5)


def test_lstm_steps_equal_the_sequence() -> None:
    torch.manual_seed(0)
    head = RecurrentHead(7, (11, 5))
    x = torch.randn(2, 13, 7)
    with torch.no_grad():
        whole, _ = head(x)
        state = head.zero_state(2)
        steps = []
        for t in range(13):
            y, state = head.step(x[:, t], state)
            steps.append(y)
        torch.testing.assert_close(torch.stack(steps, 1), whole, rtol=0, atol=1e-6)
        # Carrying the state across two halves is one sequence.
        first, mid = head(x[:, :6])
        second, _ = head(x[:, 6:], mid)
        torch.testing.assert_close(torch.cat([first, second], 1), whole, rtol=0, atol=1e-6)


# --- gradient boosting, no pickle


def test_packed_trees_predict_as_scikit_learn_does() -> None:
    from sklearn.ensemble import GradientBoostingRegressor

    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 12)).astype(np.float32)
    y = np.stack([np.sin(x[:, 0]) + x[:, 3] * x[:, 5], (x[:, 2] > 0.3) * 1.0 - x[:, 7]], 1)
    models = [
        GradientBoostingRegressor(n_estimators=40, max_depth=3, random_state=0).fit(x, y[:, o])
        for o in range(2)
    ]
    packed = PackedTrees.from_sklearn(models, [40, 25])
    test = rng.normal(size=(300, 12)).astype(np.float32)
    ours = packed.predict(test)
    np.testing.assert_allclose(ours[:, 0], models[0].predict(test), rtol=0, atol=1e-9)
    # The first 25 stages of the second model: what a validation-chosen cut keeps.
    staged = list(models[1].staged_predict(test))[24]
    np.testing.assert_allclose(ours[:, 1], staged, rtol=0, atol=1e-9)
    assert packed.depth == 3
    again = PackedTrees.from_arrays(packed.arrays())  # through the artifact's arrays
    np.testing.assert_array_equal(again.predict(test), ours)


def test_packed_trees_refuse_broken_arrays() -> None:
    from services.policy.artifact import ArtifactError

    arrays = PackedTrees.empty().arrays()
    with pytest.raises(ArtifactError, match="lack"):
        PackedTrees.from_arrays({k: v for k, v in arrays.items() if k != "value"})
    bad = {**arrays, "left": np.array([5, 1], np.int32)}
    with pytest.raises(ArtifactError, match="outside"):
        PackedTrees.from_arrays(bad)
    cyclic = {
        **arrays,
        "left": np.array([1, 0], np.int32),
        "right": np.array([1, 0], np.int32),
        "roots": np.array([0], np.int32),
        "tree_output": np.array([0], np.int32),
    }
    with pytest.raises(ArtifactError, match="cyclic"):
        PackedTrees.from_arrays(cyclic)
