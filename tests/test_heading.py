"""The follow pilot's clear-heading choice (services/sim/expert/heading.py)."""

from __future__ import annotations

import math

from services.sim.expert.heading import Keepout, clear_heading


def _deg(a: float) -> float:
    return math.degrees(a)


def test_a_clear_way_keeps_the_wanted_heading() -> None:
    found = clear_heading((0.0, 0.0), 0.3, [Keepout(0.0, 3.0, 0.5, 0.4)], horizon=2.0)
    assert found is not None and math.isclose(found[0], 0.3) and found[1] == 0


def test_a_disc_in_the_way_is_passed_at_its_soft_clearance() -> None:
    disc = Keepout(1.5, 0.0, 0.5, 0.4)
    heading, side = clear_heading((0.0, 0.0), 0.0, [disc], horizon=2.0)
    # The smallest turn that passes 0.5 m off a disc 1.5 m ahead is asin(0.5 / 1.5) = 19.5°.
    assert 19.5 <= abs(_deg(heading)) <= 25.0 and side == (1 if heading > 0 else -1)
    # The side chosen last time is kept when both sides are as good.
    assert clear_heading((0.0, 0.0), 0.0, [disc], 2.0, side=-1)[1] == -1
    assert clear_heading((0.0, 0.0), 0.0, [disc], 2.0, side=1)[1] == 1


def test_passing_tighter_costs_but_is_allowed() -> None:
    disc = Keepout(1.0, 0.0, 0.5, 0.4)
    roomy = clear_heading((0.0, 0.0), 0.0, [disc], 2.0)
    tight = clear_heading((0.0, 0.0), 0.0, [disc], 2.0, soft_cost=0.0)
    # asin(0.5) = 30° keeps the soft clearance; asin(0.4) = 23.6° only the hard one.
    assert abs(_deg(roomy[0])) >= 29.99 and 23.5 <= abs(_deg(tight[0])) < 29.99


def test_inside_the_hard_clearance_only_ways_out_are_allowed() -> None:
    disc = Keepout(0.35, 0.0, 0.5, 0.4)  # touching it, straight ahead
    heading, _ = clear_heading((0.0, 0.0), 0.0, [disc], 2.0)
    assert abs(_deg(heading)) >= 105.0  # past square to the disc (ESCAPE_ANGLE)


def test_boxed_in_is_none_and_far_discs_do_not_count() -> None:
    ring = [
        Keepout(0.3 * math.cos(a), 0.3 * math.sin(a), 0.5, 0.4)
        for a in (k * math.pi / 4 for k in range(8))
    ]
    assert clear_heading((0.0, 0.0), 0.0, ring, 2.0) is None
    far = Keepout(5.0, 0.0, 0.5, 0.4)
    assert clear_heading((0.0, 0.0), 0.0, [far], 2.0) == (0.0, 0)


def test_a_dearer_switch_holds_the_side_against_a_smaller_turn() -> None:
    disc = Keepout(1.5, -0.3, 0.5, 0.4)  # right of the way: the left is 25° less turn
    assert clear_heading((0.0, 0.0), 0.0, [disc], 2.0)[1] == 1
    # Last time it went right: the usual switch cost does not hold it there...
    assert clear_heading((0.0, 0.0), 0.0, [disc], 2.0, side=-1)[1] == 1
    # ...a dearer one does (the follower's, for the inside of the pair's turn).
    heading, side = clear_heading((0.0, 0.0), 0.0, [disc], 2.0, side=-1, switch_cost=1.0)
    assert side == -1 and _deg(heading) <= -30.0
