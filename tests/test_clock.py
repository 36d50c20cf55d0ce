"""The stack's one time base: sim time from the clock topic, or the wall clock."""

from __future__ import annotations

import pytest

from schemas.messages import Clock, Header
from telesocial.clock import StackClock, default_clock_mode


class Fake:
    def __init__(self, now: float) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def tick(stamp: float, speed: float = 1.0, paused: bool = False) -> Clock:
    return Clock(header=Header(stamp=stamp), speed=speed, period=0.1, paused=paused)


def test_sim_mode_stamps_and_times_with_the_newest_clock_message() -> None:
    wall, mono = Fake(1.8e9), Fake(1858.0)
    clock = StackClock("sim", wall=wall, monotonic=mono)
    assert clock.now() == 0.0 and clock.timing() == 0.0  # before the first tick, as ROS
    assert clock.age() == float("inf")  # never moved: the watchdog sees a dead clock
    clock.on_clock(tick(12.3))
    assert clock.now() == clock.timing() == 12.3
    mono.now += 0.05
    assert clock.now() == 12.3  # no wall time leaks into a stamp
    # Timing runs on between ticks at the clock's speed, one period at most.
    assert clock.timing() == pytest.approx(12.35)
    assert clock.age() == pytest.approx(0.05)
    mono.now += 0.5
    assert clock.timing() == pytest.approx(12.4)  # a dead sim stops it a tick on
    mono.now -= 0.5
    clock.on_clock(tick(12.3, paused=True))  # the same time again: not moved
    mono.now += 1.0
    assert clock.age() == pytest.approx(1.05) and clock.paused
    clock.on_clock(tick(0.0))  # a new simulator: its time line starts again
    assert clock.resets == 1 and clock.now() == 0.0 and clock.age() == 0.0


def test_wall_mode_stamps_with_the_wall_clock_and_times_with_the_monotonic_one() -> None:
    clock = StackClock("wall", wall=Fake(1.8e9), monotonic=Fake(1858.0))
    clock.on_clock(tick(5.0))  # a simulator elsewhere does not change a wall-clock stack
    assert clock.now() == 1.8e9 and clock.timing() == 1858.0 and clock.age() == 0.0
    assert not clock.uses_sim_time


def test_auto_mode_stamps_in_sim_time_once_heard_but_times_on_the_monotonic_clock() -> None:
    clock = StackClock("auto", wall=Fake(1.8e9), monotonic=Fake(1858.0))
    assert clock.now() == 1.8e9 and not clock.uses_sim_time
    clock.on_clock(tick(7.0))
    assert clock.now() == 7.0 and clock.uses_sim_time
    assert clock.timing() == 1858.0  # one freshness check never mixes two clocks


def test_wall_period_and_timing_follow_the_sims_speed() -> None:
    mono = Fake(0.0)
    clock = StackClock("sim", monotonic=mono)
    clock.on_clock(tick(1.0, speed=10.0))
    assert clock.wall_period(0.05) == pytest.approx(0.005)
    mono.now += 0.004
    assert clock.timing() == pytest.approx(1.04)
    clock.on_clock(tick(1.0, speed=10.0, paused=True))
    assert clock.timing() == 1.0  # paused: it stands
    assert StackClock("wall").wall_period(0.05) == 0.05


def test_mode_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TELESOCIAL_CLOCK", raising=False)
    assert default_clock_mode() == "auto"
    monkeypatch.setenv("TELESOCIAL_CLOCK", "sim")
    assert default_clock_mode() == "sim"
    monkeypatch.setenv("TELESOCIAL_CLOCK", "gps")
    with pytest.raises(ValueError, match="TELESOCIAL_CLOCK"):
        default_clock_mode()
    with pytest.raises(ValueError, match="clock mode"):
        StackClock("gps")  # type: ignore[arg-type]
