"""SafetyLimiter with a fake clock: mux, limits, proximity, watchdog, e-stop, bad input."""

from __future__ import annotations

import itertools
import math

import pytest

from schemas.messages import Detection, Detections, EStop, Header, Tracks, Twist
from services.perception.tracks import make_track
from services.safety import SafetyConfig, SafetyLimiter
from telesocial.config import ConfigError, from_dict

DT = 0.05


def twist(v: float, omega: float = 0.0, source: str = "policy") -> Twist:
    return Twist(header=Header(), v=v, omega=omega, source=source)


def laser(*points: tuple[float, float]) -> Detections:
    return Detections(
        header=Header(), sensor="laser", detections=[Detection(x=x, y=y) for x, y in points]
    )


def tracks(*points: tuple[float, float]) -> Tracks:
    return Tracks(
        header=Header(),
        tracks=[
            make_track(k, x, y, 0.0, 0.0, confidence=1.0, age=1.0, is_target=False)
            for k, (x, y) in enumerate(points)
        ],
    )


class Rig:
    """A limiter on a fake clock, with helpers that advance it one period at a time."""

    def __init__(self, **overrides: object) -> None:
        self.t = 100.0
        # The figures below are written for a 0.6 m/s base, whatever the world's is.
        self.config = from_dict(SafetyConfig, {"v_max": 0.6, **overrides})
        self.lim = SafetyLimiter(self.config, clock=lambda: self.t)

    def step(
        self,
        *,
        policy: Twist | None = None,
        pilot: Twist | None = None,
        people: tuple[tuple[float, float], ...] | None = (),
    ) -> Twist:
        """One period: optional inputs at the current time, then a tick."""
        self.t += DT
        if people is not None:
            self.lim.on_laser(laser(*people), self.t)
        if policy is not None:
            self.lim.on_policy(policy, self.t)
        if pilot is not None:
            self.lim.on_pilot(pilot, self.t)
        return self.lim.tick(self.t)[0]

    def run(self, n: int, **inputs: object) -> list[Twist]:
        return [self.step(**inputs) for _ in range(n)]  # type: ignore[arg-type]


def test_idle_gives_zeros_every_tick_never_silence() -> None:
    rig = Rig()
    out = rig.run(10)
    assert all(t.v == 0.0 and t.omega == 0.0 for t in out)
    assert rig.lim.state == "idle" and out[-1].source == "safety"


def test_accel_ramp_then_cruise_at_the_command() -> None:
    rig = Rig()
    out = rig.run(40, policy=twist(0.5, 0.5))
    dv = [b.v - a.v for a, b in itertools.pairwise(out)]
    assert max(dv) <= 0.6 * DT + 1e-9
    assert out[0].v == pytest.approx(0.6 * DT) and "accel" in out[0].limits
    assert out[-1].v == pytest.approx(0.5) and out[-1].omega == pytest.approx(0.5)
    assert rig.lim.state == "ok" and out[-1].source == "policy" and out[-1].limits == []


def test_static_limits_clamp_v_and_omega() -> None:
    rig = Rig()
    out = rig.run(60, policy=twist(1.5, -3.0))
    assert out[-1].v == pytest.approx(0.6) and out[-1].omega == pytest.approx(-1.2)
    assert {"v_max", "omega_max"} <= set(out[-1].limits)
    rig = Rig()
    out = rig.run(60, policy=twist(-1.0))
    assert out[-1].v == pytest.approx(-0.2) and "v_min" in out[-1].limits


def test_fresh_pilot_beats_policy_and_policy_takes_over_when_pilot_goes_stale() -> None:
    rig = Rig()
    rig.run(30, policy=twist(0.4), pilot=twist(0.2, source="pilot"))
    assert rig.lim.output[0] == pytest.approx(0.2) and rig.lim.source == "pilot"
    # Pilot stops talking: fresh for 250 ms more, then the policy wins.
    out = rig.run(4, policy=twist(0.4))
    assert all(t.source == "pilot" for t in out[:4])
    out = rig.run(20, policy=twist(0.4))
    assert out[-1].source == "policy" and out[-1].v == pytest.approx(0.4)


def test_watchdog_ramps_down_at_decel_after_fresh_time() -> None:
    rig = Rig()
    rig.run(40, policy=twist(0.6, 1.2))
    assert rig.lim.output == pytest.approx((0.6, 1.2))
    out = rig.run(30)
    held = [t for t in out if t.v == pytest.approx(0.6)]
    assert len(held) == 5  # fresh for 250 ms = 5 periods
    ramp = out[5:]
    dv = [a.v - b.v for a, b in itertools.pairwise(ramp)]
    assert max(dv) <= 1.2 * DT + 1e-9
    first_zero = next(k for k, t in enumerate(out) if t.v == 0.0)
    assert first_zero * DT <= 0.25 + 0.6 / 1.2 + DT
    assert "no_command" in out[6].limits and out[-1].omega == 0.0
    assert rig.lim.state == "idle"


def test_a_late_tick_moves_at_most_max_dt_of_acceleration() -> None:
    rig = Rig()
    rig.step(policy=twist(0.6))
    rig.t += 5.0  # the timer stalled for 5 s
    rig.lim.on_laser(laser(), rig.t)
    rig.lim.on_policy(twist(0.6), rig.t)
    v = rig.lim.tick(rig.t)[0].v
    assert v <= 0.6 * DT + 0.6 * 0.2 + 1e-9


def test_slow_zone_caps_speed_with_the_nearest_person_ahead() -> None:
    rig = Rig()
    out = rig.run(60, policy=twist(0.6), people=((1.05, 0.0),))
    cap = 0.1 + 0.5 * (1.05 - 0.6) / 0.9
    assert out[-1].v == pytest.approx(cap) and "slow_zone" in out[-1].limits
    # Behind the robot the same person does not slow forward motion.
    rig = Rig()
    out = rig.run(60, policy=twist(0.6), people=((-1.05, 0.0),))
    assert out[-1].v == pytest.approx(0.6)
    assert rig.lim.nearest == pytest.approx(1.05)


def test_stop_zone_blocks_motion_towards_the_person_only() -> None:
    rig = Rig()
    out = rig.run(20, policy=twist(0.3), people=((0.5, 0.1),))
    assert all(t.v == 0.0 for t in out) and "stop_zone" in out[-1].limits
    assert rig.lim.state == "stopped"
    # Backing away is allowed, and so is rotating in place.
    out = rig.run(20, policy=twist(-0.2, 0.8), people=((0.5, 0.1),))
    assert out[-1].v == pytest.approx(-0.2) and out[-1].omega == pytest.approx(0.8)
    # A person beside the path (lateral offset beyond the contact distance) does not stop it.
    rig = Rig()
    out = rig.run(40, policy=twist(0.3), people=((0.05, 0.58),))
    assert out[-1].v > 0.0


def test_stop_zone_blocks_reversing_into_someone_behind() -> None:
    rig = Rig()
    out = rig.run(20, policy=twist(-0.2), people=((-0.4, 0.0),))
    assert all(t.v == 0.0 for t in out)
    out = rig.run(20, policy=twist(0.3), people=((-0.4, 0.0),))
    assert out[-1].v > 0.0


def test_rotation_in_place_blocked_only_when_configured() -> None:
    rig = Rig(stop_rotation=True)
    out = rig.run(20, policy=twist(0.0, 0.8), people=((0.4, 0.0),))
    assert all(t.omega == 0.0 for t in out) and "stop_zone" in out[-1].limits
    rig = Rig()
    out = rig.run(20, policy=twist(0.0, 0.8), people=((0.4, 0.0),))
    assert out[-1].omega == pytest.approx(0.8)


def test_a_person_stepping_into_the_stop_zone_is_a_hard_stop() -> None:
    rig = Rig()
    rig.run(40, policy=twist(0.6))
    assert rig.lim.output[0] == pytest.approx(0.6)
    out = rig.step(policy=twist(0.6), people=((0.5, 0.0),))
    assert out.v == 0.0 and "hard_stop" in out.limits
    rig = Rig(hard_stop=False)
    rig.run(40, policy=twist(0.6))
    out = rig.step(policy=twist(0.6), people=((0.5, 0.0),))
    assert out.v == pytest.approx(0.6 - 1.2 * DT)


def test_tracks_count_as_perception_and_as_people() -> None:
    rig = Rig()
    for _ in range(20):
        rig.t += DT
        rig.lim.on_tracks(tracks((0.5, 0.0)), rig.t)
        rig.lim.on_policy(twist(0.3), rig.t)
        out = rig.lim.tick(rig.t)[0]
    assert out.v == 0.0 and "stop_zone" in out.limits
    assert "perception_stale" not in out.limits


def test_stale_perception_stops_and_creep_is_configurable() -> None:
    rig = Rig()
    rig.run(40, policy=twist(0.5))
    out = rig.run(30, policy=twist(0.5), people=None)  # the laser goes quiet
    assert out[9].v == pytest.approx(0.5)  # 0.45 s: still seeing
    assert "perception_stale" in out[10].limits and out[10].v < 0.5
    assert out[-1].v == 0.0 and rig.lim.state == "stopped"
    rig = Rig(stale_perception="creep")
    out = rig.run(40, policy=twist(0.5, 1.0), people=None)
    assert out[-1].v == pytest.approx(0.05) and out[-1].omega == pytest.approx(0.3)
    assert "creep" in out[-1].limits


def test_no_perception_ever_means_no_motion() -> None:
    rig = Rig()
    out = rig.run(20, policy=twist(0.5), people=None)
    assert all(t.v == 0.0 for t in out)


def test_estop_latches_through_1000_commands_until_an_explicit_reset() -> None:
    rig = Rig()
    rig.run(40, policy=twist(0.6, 1.0))
    rig.lim.engage_estop("test", "pytest")
    out = rig.step(policy=twist(0.6, 1.0))
    assert out.v == 0.0 and out.omega == 0.0 and out.limits == ["estop"]  # within one period
    moving = 0
    for k in range(1000):
        source = "pilot" if k % 2 else "policy"
        cmd = twist(0.6, 1.0, source)
        out = rig.step(**{source: cmd})  # type: ignore[arg-type]
        moving += out.v != 0.0 or out.omega != 0.0
    assert moving == 0 and rig.lim.state == "estop"
    assert rig.lim.status().estop_latched
    # Time alone does not release it, nor does a reset on the topic (not configured).
    rig.t += 3600.0
    assert not rig.lim.on_estop(EStop(header=Header(), engage=False, origin="someone"))
    assert rig.step(policy=twist(0.6)).v == 0.0
    assert rig.lim.counters["ignored_topic_resets"] == 1
    assert rig.lim.reset_estop("done", "pytest")
    # Commands from before the reset are forgotten: motion waits for a new one.
    assert rig.step().v == 0.0
    out = rig.run(5, policy=twist(0.6))
    assert out[0].v == pytest.approx(0.6 * DT) and out[-1].v > 0.0
    assert rig.lim.counters["estops"] == 1 and rig.lim.counters["resets"] == 1


def test_an_episode_reset_keeps_the_estop_latched() -> None:
    # The lockstep runner calls reset() at every episode; only reset_estop releases.
    rig = Rig()
    rig.run(40, policy=twist(0.6, 1.0))
    rig.lim.engage_estop("test", "pytest")
    rig.lim.reset()
    assert rig.lim.estop_latched and rig.lim.estop_reason == "test"
    out = rig.run(20, policy=twist(0.6, 1.0))
    assert all(t.v == 0.0 and t.omega == 0.0 and t.limits == ["estop"] for t in out)
    assert rig.lim.status().estop_latched and rig.lim.state == "estop"


def test_estop_message_engages_and_topic_reset_only_when_configured() -> None:
    rig = Rig(reset_via_topic=True)
    rig.lim.on_estop(EStop(header=Header(), engage=True, reason="button", origin="monitor"))
    assert rig.lim.estop_latched and rig.lim.estop_reason == "button"
    assert rig.lim.on_estop(EStop(header=Header(), engage=False, origin="monitor"))
    assert not rig.lim.estop_latched


@pytest.mark.parametrize(
    ("v", "omega"), [(math.nan, 0.0), (0.1, math.inf), (-math.inf, 0.0), (5.0, 0.0), (0.1, -9.0)]
)
def test_bad_commands_are_rejected_counted_and_never_forwarded(v: float, omega: float) -> None:
    rig = Rig()
    rig.run(40, policy=twist(0.3))
    assert not rig.lim.on_policy(twist(v, omega), rig.t)
    assert rig.lim.counters["rejected_policy"] == 1
    # The bad command withdrew the good one before it: the watchdog ramps down.
    out = rig.run(20)
    assert all(math.isfinite(t.v) and math.isfinite(t.omega) for t in out)
    assert out[0].v < 0.3 and out[-1].v == 0.0
    assert rig.lim.status().counters["rejected_policy"] == 1


def test_non_finite_perception_is_rejected_whole() -> None:
    rig = Rig()
    assert not rig.lim.on_laser(laser((math.nan, 0.0), (2.0, 0.0)), rig.t)
    assert not rig.lim.on_tracks(tracks((0.5, math.inf)), rig.t)
    assert rig.lim.counters["rejected_laser"] == 1 and rig.lim.counters["rejected_tracks"] == 1
    out = rig.run(5, policy=twist(0.5), people=None)
    assert all(t.v == 0.0 for t in out)  # still blind


def test_config_unknown_keys_and_bad_values_name_themselves() -> None:
    with pytest.raises(ConfigError, match="fresh_tme"):
        from_dict(SafetyConfig, {"fresh_tme": 0.3})
    with pytest.raises(ConfigError, match="decel"):
        from_dict(SafetyConfig, {"decel": -1.0})
    with pytest.raises(ConfigError, match="stale_perception"):
        from_dict(SafetyConfig, {"stale_perception": "run"})
    assert SafetyConfig(v_max=0.6).ramp_time == pytest.approx(0.5)


def test_defaults_are_the_worlds_robot_limits() -> None:
    from services.sim.world import RobotLimits

    limits, cfg = RobotLimits(), SafetyConfig()
    assert (cfg.v_min, cfg.v_max, cfg.omega_max) == (limits.v_min, limits.v_max, limits.omega_max)
    assert (cfg.accel, cfg.decel, cfg.alpha) == (limits.accel, limits.decel, limits.alpha)


def test_lockstep_protocol_adapter_attributes_the_command() -> None:
    lim = SafetyLimiter(SafetyConfig(v_max=0.6))
    cmd = Twist(header=Header(), v=0.3, omega=0.0, source="policy", policy="p", artifact="abc")
    out = lim.limit(cmd, tracks(), laser(), 1.0)
    assert out.source == "policy" and out.policy == "p" and out.artifact == "abc"
    assert 0.0 < out.v <= 0.6 * DT + 1e-9
    lim.reset()
    assert lim.output == (0.0, 0.0)


class _FakeNode:
    """What SafetyService needs of a Node: its clock and publish."""

    def __init__(self, clock) -> None:
        self.clock = clock
        self.instance = "test:1"
        self.sent: list[tuple[str, object]] = []

    def publish(self, name: str, message: object) -> None:
        self.sent.append((name, message))


def test_in_sim_time_a_frozen_clock_stops_the_base_at_once() -> None:
    """Freshness runs in sim time, which a dead simulator freezes: the wall-clock watchdog
    on the clock itself is what stops the base then, with no ramp and no latch."""
    from schemas.messages import Clock
    from services.safety.__main__ import SafetyService
    from telesocial.clock import StackClock

    wall = [100.0]
    clock = StackClock("sim", monotonic=lambda: wall[0])
    node = _FakeNode(clock)
    service = SafetyService(node, SafetyLimiter(SafetyConfig()))  # type: ignore[arg-type]

    def sim_tick(t: float, paused: bool = False) -> None:
        clock.on_clock(Clock(header=Header(stamp=t), paused=paused))
        service.limiter.on_laser(Detections(header=Header(stamp=t), sensor="laser"), t)
        service.limiter.on_policy(
            Twist(header=Header(stamp=t), v=0.5, omega=0.0, source="policy"), t
        )
        service.tick()
        wall[0] += 0.1

    def last(topic: str):
        return next(m for name, m in reversed(node.sent) if name == topic)

    service.tick()
    assert last("base/cmd_vel").limits == ["clock_stale"]  # no clock yet: nothing moves
    for k in range(30):
        sim_tick(k * 0.1)
    base = last("base/cmd_vel")
    assert base.v > 0.3 and base.header.stamp == pytest.approx(2.9)  # stamped in sim time
    assert base.instance == "test:1"  # the base obeys one limiter: this one says who it is
    wall[0] += 1.0  # the sim died: sim time stands still, so does the command's age
    service.tick()
    base, status = last("base/cmd_vel"), last("safety/status")
    assert (base.v, base.limits, status.state) == (0.0, ["clock_stale"], "stopped")
    assert not status.estop_latched
    sim_tick(3.0, paused=True)  # a paused sim says so
    wall[0] += 1.0
    service.tick()
    assert last("base/cmd_vel").limits == ["sim_paused"]
    for k in range(31, 35):  # running again: it moves again, ramping up from zero
        sim_tick(k * 0.1)
    assert 0.0 < last("base/cmd_vel").v < 0.5
