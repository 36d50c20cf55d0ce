"""Target switches in a sequence of tracks messages: `is_target` moving to another track.

A switch is a tracks message whose target id is set and differs from the last
target id set earlier in the sequence (a target lost for a while and taken
again under its own id is no switch; one taken again under another id is).
The policy acts on `is_target`, so each switch is the robot turning to
someone else: the right thing when the pilot chose someone else, a stranger
otherwise. Run over one episode at a time (ids start again each episode).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

from schemas.messages import Tracks


class Switch(NamedTuple):
    index: int
    old: int
    new: int


def count_switches(sequence: Iterable[Tracks | None]) -> list[Switch]:
    """Every switch of the target id over `sequence` (None: no output that tick)."""
    out: list[Switch] = []
    last: int | None = None
    for index, tracks in enumerate(sequence):
        target = None if tracks is None else tracks.target_id
        if target is None:
            continue
        if last is not None and target != last:
            out.append(Switch(index, last, target))
        last = target
    return out
