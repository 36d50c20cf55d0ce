"""Property: whatever arrives, base/cmd_vel stays finite and inside every limit.

10^5 generated input sequences in all: hypothesis draws 500 examples (each a
sequence of steps it can shrink, plus a seed), and each example also runs 199
more sequences that a `random.Random(seed)` expands from the same step
distribution on fresh limiters, so 500 × 200 = 100,000 sequences. A counter
checks the total. Steps mix irregular tick intervals (0 to 0.3 s, past
max_dt), pilot and policy commands with NaN, ±inf and out-of-range values,
laser and track frames (people in the stop and slow zones, non-finite
points), e-stops and resets.

Checked at every tick: v and ω finite; v_min ≤ v ≤ v_max, |ω| ≤ omega_max;
|v| grows at most accel·dt and shrinks at most decel·dt (dt = the tick
interval clamped to [0, max_dt]; the first tick's is one period) except on an
e-stop or a stop-zone hard stop, which go to zero at once; ω changes at most
alpha·dt except on an e-stop; zero whenever the e-stop is latched.
"""

from __future__ import annotations

import math
import random
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas.codec import encode
from schemas.messages import Detection, Detections, Header, Tracks, Twist
from services.perception.tracks import make_track
from services.safety import SafetyConfig, SafetyLimiter

EXAMPLES = 500
PER_EXAMPLE = 200
CONFIG = SafetyConfig()
EPS = 1e-9
WILD = (math.nan, math.inf, -math.inf, 1e6, -3.0, 3.0, 7.0)

Step = tuple[float, str, tuple[float, float] | None, tuple[tuple[float, float], ...] | None]
# (dt, event, command (v, ω) or None, people points or None)

_counted = {"sequences": 0, "ticks": 0}


def _twist(v: float, w: float, source: str) -> Twist:
    return Twist(header=Header(), v=v, omega=w, source=source)


def _points_frame(points: tuple[tuple[float, float], ...], tracks: bool) -> Detections | Tracks:
    if not tracks:
        return Detections(
            header=Header(), sensor="laser", detections=[Detection(x=x, y=y) for x, y in points]
        )
    return Tracks(
        header=Header(),
        tracks=[
            make_track(k, x, y, 0.0, 0.0, confidence=1.0, age=1.0, is_target=False)
            for k, (x, y) in enumerate(points)
        ],
    )


def run_sequence(steps: list[Step]) -> None:
    """Feed one sequence to a fresh limiter and check every output."""
    lim = SafetyLimiter(CONFIG, clock=lambda: 0.0)
    now, last_tick = 10.0, None
    v_prev = w_prev = 0.0
    for k, (dt, event, command, people) in enumerate(steps):
        now += dt
        if people is not None:
            frame = _points_frame(people, tracks=k % 3 == 0)
            if isinstance(frame, Tracks):
                lim.on_tracks(frame, now)
            else:
                lim.on_laser(frame, now)
        if command is not None:
            (lim.on_pilot if event == "pilot" else lim.on_policy)(_twist(*command, event), now)
        if event == "estop":
            lim.engage_estop("prop", "test", now)
        elif event == "reset":
            lim.reset_estop("prop", "test", now)
        twist, status = lim.tick(now)
        step_dt = CONFIG.period if last_tick is None else min(max(now - last_tick, 0), 0.2)
        last_tick = now
        v, w = twist.v, twist.omega
        assert math.isfinite(v) and math.isfinite(w), (v, w)
        assert CONFIG.v_min - EPS <= v <= CONFIG.v_max + EPS, v
        assert abs(w) <= CONFIG.omega_max + EPS, w
        exempt = "estop" in twist.limits or "hard_stop" in twist.limits
        if v_prev * v < 0:  # through zero: brake to zero, then speed up
            assert exempt or abs(v_prev) <= CONFIG.decel * step_dt + EPS, (v_prev, v)
            assert abs(v) <= CONFIG.accel * step_dt + EPS, (v_prev, v)
        elif abs(v) > abs(v_prev):
            assert abs(v) - abs(v_prev) <= CONFIG.accel * step_dt + EPS, (v_prev, v, step_dt)
        else:
            assert exempt or abs(v_prev) - abs(v) <= CONFIG.decel * step_dt + EPS, (v_prev, v)
        assert "estop" in twist.limits or abs(w - w_prev) <= CONFIG.alpha * step_dt + EPS
        if status.estop_latched:
            assert v == 0.0 and w == 0.0
        v_prev, w_prev = v, w
        _counted["ticks"] += 1
    if steps:
        encode(twist)  # the last output also passes the wire's own validation
    _counted["sequences"] += 1


# -- hypothesis's own sequences ----------------------------------------------

speeds = st.one_of(st.floats(-1.0, 1.5), st.sampled_from(WILD))
turns = st.one_of(st.floats(-2.0, 2.0), st.sampled_from(WILD))
coords = st.one_of(st.floats(-2.0, 2.0), st.sampled_from((math.nan, math.inf)))
people = st.none() | st.lists(st.tuples(coords, coords), max_size=3).map(tuple)
step = st.tuples(
    st.one_of(st.just(0.05), st.floats(0.0, 0.3)),
    st.sampled_from(("policy", "policy", "pilot", "pilot", "none", "estop", "reset")),
    st.none() | st.tuples(speeds, turns),
    people,
)


# -- the seeded expansion --------------------------------------------------


def _value(rng: random.Random, lo: float, hi: float) -> float:
    return rng.choice(WILD) if rng.random() < 0.05 else rng.uniform(lo, hi)


def random_sequence(rng: random.Random) -> list[Step]:
    steps: list[Step] = []
    for _ in range(rng.randint(1, 5)):
        dt = 0.05 if rng.random() < 0.6 else rng.uniform(0.0, 0.3)
        event = rng.choices(("policy", "pilot", "none", "estop", "reset"), (4, 4, 2, 0.3, 0.3))[0]
        command = None if event in ("none",) else (_value(rng, -1, 1.5), _value(rng, -2, 2))
        pts = None
        if rng.random() < 0.85:
            pts = tuple(
                (_value(rng, -1.6, 1.6), _value(rng, -1.6, 1.6)) for _ in range(rng.randint(0, 2))
            )
        steps.append((dt, event, command, pts))
    return steps


@settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(steps=st.lists(step, max_size=20), seed=st.integers(0, 2**32 - 1))
def _property(steps: list[Any], seed: int) -> None:
    run_sequence(steps)
    rng = random.Random(seed)
    for _ in range(PER_EXAMPLE - 1):
        run_sequence(random_sequence(rng))


def test_output_never_exceeds_a_limit_nor_goes_non_finite_over_1e5_sequences() -> None:
    _counted.update(sequences=0, ticks=0)
    _property()
    assert _counted["sequences"] >= 100_000, _counted
    print(f"\nproperty: {_counted['sequences']} sequences, {_counted['ticks']} ticks")
