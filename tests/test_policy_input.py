"""policy/input: the painted image packs losslessly, at a bounded rate, only for painters."""

from __future__ import annotations

import numpy as np

from schemas.codec import decode, encode
from schemas.messages import Header, PolicyInput, Track, Tracks
from services.policy.input_view import InputView, pack_ternary, unpack_ternary
from services.policy.registry import create


def _tracks() -> Tracks:
    person = dict(rho=1.0, phi=0.0, rho_dot=0.0, phi_dot=0.0, vx=0.3, vy=0.0, confidence=1.0)
    return Tracks(
        header=Header(stamp=3.0),
        tracks=[
            Track(id=1, x=1.0, y=0.5, age=1.0, is_target=True, **person),
            Track(id=2, x=-2.0, y=-1.0, age=1.0, **person),
        ],
    )


def test_pack_and_unpack_are_inverse_for_odd_sizes() -> None:
    rng = np.random.default_rng(0)
    for size in (8, 9, 64):
        image = rng.integers(0, 3, (size, size), dtype=np.uint8)
        assert np.array_equal(unpack_ternary(pack_ternary(image), size), image)
    assert len(pack_ternary(np.zeros((64, 64), np.uint8))) == 1368  # 1 KiB, base64


def test_dbsoc_input_at_most_five_a_second_and_none_for_lstm() -> None:
    now = [0.0]
    view = InputView(rate=5.0, clock=lambda: now[0])
    dbsoc = create("dbsoc")
    sent = []
    for tick in range(20):  # 2 s at 10 Hz
        now[0] = tick * 0.1
        message = view.message(dbsoc, _tracks())
        if message is not None:
            sent.append(message)
    assert len(sent) == 10
    wire = decode(encode(sent[0]), PolicyInput)
    image = unpack_ternary(wire.pixels, wire.size)
    assert wire.policy == "dbsoc" and wire.header.stamp == 3.0
    assert {0, 1, 2} == set(np.unique(image).tolist())  # nobody, a person, the target
    assert np.array_equal(image, dbsoc.painter.paint(_tracks()))
    assert view.message(create("lstm"), _tracks()) is None
    assert view.message(create("hardcoded"), _tracks()) is None
