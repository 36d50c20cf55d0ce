"""Typed configuration of the people tracker, its naive baseline and the perception service.

Every threshold of the tracker is here with its default and why. Sensor noise
and field-of-view defaults are the sensors' datasheet-style models (the ones
services/sim/sensors.py simulates); a real robot sets its own in a
--tracker-config file.

TrackerConfig (services/perception/tracker.py):

    parameter                  default      why
    accel_sigma                1.5 m/s²     white-noise acceleration of the constant-velocity
                                            model: people start, stop and turn within ~1 s
    init_speed_sigma           0.8 m/s      velocity σ of a new track: anything from standing
                                            to a brisk walk
    laser_sigma                0.05 m       leg-pair centroid error per axis
    rgbd_sigma_base            0.02 m       RGB-D lateral σ, and the radial σ up close
    rgbd_sigma_quad            0.006 /m     RGB-D radial σ = base + quad·d² (depth error ∝ d²)
    laser_range                (0.1, 8.0) m where the laser detector sees people (misses
                                            outside it are not misses)
    rgbd_range                 (0.5, 4.5) m the depth camera's working range
    rgbd_fov_deg               58°          the camera's field of view, centred ahead
    gate_chi2                  9.21         Mahalanobis gate: 99 % of true detections of a
                                            track (χ², 2 dof)
    gate_distance              0.6 m        and never farther than this, however uncertain a
                                            coasting track is (0.6 m is what a walker's
                                            change of pace moves them in half a second)
    gate_min_distance          0.3 m        ...and always as far as this: a filter can be too
                                            sure of a person who suddenly sidesteps (people
                                            are >= 0.5 m apart, so this takes no one else's)
    birth_exclusion            0.4 m        an unassociated detection this close to a track
                                            starts no new track (people are >= 0.5 m apart,
                                            discs of 0.25 m): it is a second echo
    confirm_hits, confirm_window  3, 5      N hits in the first M frames confirm a track
    confirm_min_confidence     0.6          ...counting only detections scoring at least this:
                                            furniture legs score lower than people on the
                                            laser, and are seen only 30 % of the frames
    tentative_max_misses       2            a tentative track missed twice in a row goes
    detection_rate_alpha       0.1          a track's detection rate is the running mean
                                            (EMA, ~10 frames) of confident hits over the
                                            frames it should have been seen in...
    min_detection_rate         0.35         ...and a confirmed track under this goes: a person
                                            in view is detected ~85 % of frames with a
                                            confident score, a furniture leg ~10 %
                                            (a new track starts at an even 0.5)
    target_min_detection_rate  0.2          the target's bar is lower: losing it costs more
    max_misses                 4            a young confirmed track: 0.4 s unseen while it
                                            should have been seen (in view, not occluded)
    max_misses_mature          15           a mature one survives 1.5 s of misses
    target_max_misses          30           the pilot's target 3 s: it is the one that matters
    mature_age                 2.0 s        a confirmed track this old is mature
    max_coast                  1.0 s        unseen this long (out of view or occluded) goes
    max_coast_mature           3.0 s        ...a mature track after this long
    target_max_coast           5.0 s        ...the target after this long (a person who comes
                                            back later still gets their id back, see relink)
    max_position_sigma         3.0 m        a track this uncertain (√(σx² + σy²)) is no use
                                            to anyone (a sanity cap: the coast limits come
                                            first, by then σ is ~1-2 m)
    merge_distance             0.3 m        two tracks this close are one person (discs of
                                            0.25 m cannot be nearer than 0.5 m): merged
    person_radius              0.25 m       for occlusion reasoning: a person is a disc...
    occlusion_fraction         0.7          ...and one this much hidden behind nearer tracks
                                            is not expected to be seen (no miss counted,
                                            for mature tracks and the target: the ones
                                            allowed to outlast an occlusion)
    publish_max_gap            0.15 s       a confirmed track is published while it was seen
                                            this recently (one missed frame is bridged; a
                                            person now occluded or out of view is kept, not
                                            shown); the target always is
    confidence_scale           0.5 m        confidence = exp(-σ_pos / scale), σ_pos the
                                            position's √(σx² + σy²): 0.87 at 7 cm
    select_radius              0.5 m        the pilot's click picks the nearest track this close
                                            (people are >= 0.5 m apart)
    reacquire_speed            1.0 m/s      a lost target may have walked this fast...
    reacquire_radius_max       2.0 m        ...up to this far from where it was last seen
    target_lost_timeout        30.0 s       after this the lost target is forgotten
    reacquire_min_rate         0.6          a new track takes over a lost target only once
                                            its detection rate says it is a person
    companion_radius           1.5 m        a lost or hidden target is searched for where
    companion_speed_diff       0.5 m/s      its companion (a track this near, moving alike,
                                            or the one hiding the chosen point) takes it
    companion_radius_max       1.0 m        ...and then within this of where it should be
    relink_min_gap             0.3 s        a confirmed track unseen this long is lost from
                                            sight; a new track confirmed where that person
                                            could have walked to since (their last velocity
    relink_carry               1.0 s        carried on this long, people stop; a radius
                                            growing at reacquire_speed from select_radius
    relink_radius_max          2.0 m        up to this, as for the target) continues it
                                            under its old id
    relink_max_age             10.0 s       ...and so does one deleted at most this long ago
                                            (its id and age come back)
    appearance_alpha           0.2          a track's looks: running mean (EMA, ~5 camera
                                            frames) of its detections' descriptors
                                            (services/perception/appearance.py), following a
                                            person from one light into another...
    appearance_min_count       3            ...known after this many descriptors; unknown
                                            looks have no say (position alone decides)
    appearance_weight          4.0          cost per unit of cosine distance added to a camera
                                            pair's d² + ln|S|: one person ~0.05 (+0.2), two
                                            people ~1 (+4, as a 2σ position error)
    appearance_gate            0.45         past this cosine distance a detection is not the
                                            track's person: not given to it, not its echo; not
                                            merged, relinked or continued across it either
                                            (the same person in two lights, half hidden:
                                            ~0.1-0.2; two people in different clothes: 1 ± 0.35)
    appearance_match           0.2          a lost target is found by a track that looks this
                                            much like it...
    appearance_radius_max      4.0 m        ...within this of where it was searched for (the
                                            position-only search stops at 2 m)
    appearance_conflicts       3            camera frames in a row in which the target's track
                                            had a detection right at it that looked like
                                            someone else, and none that looked like the
                                            target: the track is on someone else; it goes on
                                            as theirs and the target is searched for...
    appearance_release_count   10           ...once its looks are built from this many
                                            descriptors (a few, of a half-hidden person,
                                            can be wrong: a false release loses the target)

NaiveConfig (services/perception/naive.py), the baseline to beat:

    gate_distance              0.75 m       nearest neighbour within this (no prediction)
    fuse_distance              0.3 m        an RGB-D detection this near a laser one is the
                                            same person (averaged)
    confirm_hits               2            consecutive hits before a track is shown
    max_misses                 1            a track missed once more than this goes
    select_radius              1.0 m        as the tracker's
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from telesocial.config import ConfigError


def _finite(name: str, value: float, low: float = 0.0, high: float = math.inf) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and low <= value <= high):
        raise ConfigError(name, f"must be a finite number in [{low}, {high}], got {value!r}")


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(name, f"must be a finite number > 0, got {value!r}")


def _count(name: str, value: int, low: int = 0) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
        raise ConfigError(name, f"must be an integer >= {low}, got {value!r}")


def _interval(name: str, value: tuple[float, float]) -> None:
    if not (
        isinstance(value, tuple | list)
        and len(value) == 2
        and all(isinstance(v, int | float) and math.isfinite(v) for v in value)
        and 0 <= value[0] < value[1]
    ):
        raise ConfigError(name, f"must be (low, high) with 0 <= low < high, got {value!r}")


@dataclass(frozen=True)
class TrackerConfig:
    accel_sigma: float = 1.5
    init_speed_sigma: float = 0.8
    laser_sigma: float = 0.05
    rgbd_sigma_base: float = 0.02
    rgbd_sigma_quad: float = 0.006
    laser_range: tuple[float, float] = (0.1, 8.0)
    rgbd_range: tuple[float, float] = (0.5, 4.5)
    rgbd_fov_deg: float = 58.0
    gate_chi2: float = 9.21
    gate_distance: float = 0.6
    gate_min_distance: float = 0.3
    birth_exclusion: float = 0.4
    confirm_hits: int = 3
    confirm_window: int = 5
    confirm_min_confidence: float = 0.6
    tentative_max_misses: int = 2
    detection_rate_alpha: float = 0.1
    min_detection_rate: float = 0.35
    target_min_detection_rate: float = 0.2
    max_misses: int = 4
    max_misses_mature: int = 15
    target_max_misses: int = 30
    mature_age: float = 2.0
    max_coast: float = 1.0
    max_coast_mature: float = 3.0
    target_max_coast: float = 5.0
    max_position_sigma: float = 3.0
    merge_distance: float = 0.3
    person_radius: float = 0.25
    occlusion_fraction: float = 0.7
    publish_max_gap: float = 0.15
    confidence_scale: float = 0.5
    select_radius: float = 0.5
    reacquire_speed: float = 1.0
    reacquire_radius_max: float = 2.0
    target_lost_timeout: float = 30.0
    reacquire_min_rate: float = 0.6
    companion_radius: float = 1.5
    companion_speed_diff: float = 0.5
    companion_radius_max: float = 1.0
    relink_min_gap: float = 0.3
    relink_carry: float = 1.0
    relink_radius_max: float = 2.0
    relink_max_age: float = 10.0
    appearance_alpha: float = 0.2
    appearance_min_count: int = 3
    appearance_weight: float = 4.0
    appearance_gate: float = 0.45
    appearance_match: float = 0.2
    appearance_radius_max: float = 4.0
    appearance_conflicts: int = 3
    appearance_release_count: int = 10

    def __post_init__(self) -> None:
        for name in (
            "accel_sigma",
            "init_speed_sigma",
            "laser_sigma",
            "rgbd_sigma_base",
            "gate_chi2",
            "gate_distance",
            "person_radius",
            "confidence_scale",
            "select_radius",
            "max_position_sigma",
        ):
            _positive(name, getattr(self, name))
        for name in (
            "rgbd_sigma_quad",
            "birth_exclusion",
            "gate_min_distance",
            "mature_age",
            "max_coast",
            "max_coast_mature",
            "target_max_coast",
            "merge_distance",
            "publish_max_gap",
            "reacquire_speed",
            "target_lost_timeout",
        ):
            _finite(name, getattr(self, name))
        _finite("rgbd_fov_deg", self.rgbd_fov_deg, 1e-6, 360.0)
        _finite("confirm_min_confidence", self.confirm_min_confidence, 0.0, 1.0)
        _finite("occlusion_fraction", self.occlusion_fraction, 0.0, 1.0)
        _finite("detection_rate_alpha", self.detection_rate_alpha, 1e-6, 1.0)
        _finite("min_detection_rate", self.min_detection_rate, 0.0, 1.0)
        _finite("target_min_detection_rate", self.target_min_detection_rate, 0.0, 1.0)
        _finite("reacquire_min_rate", self.reacquire_min_rate, 0.0, 1.0)
        _finite("companion_radius", self.companion_radius)
        _finite("companion_speed_diff", self.companion_speed_diff)
        _finite("companion_radius_max", self.companion_radius_max)
        _finite("relink_min_gap", self.relink_min_gap)
        _finite("relink_carry", self.relink_carry)
        _finite("relink_radius_max", self.relink_radius_max)
        _finite("relink_max_age", self.relink_max_age)
        _finite("appearance_alpha", self.appearance_alpha, 1e-6, 1.0)
        _count("appearance_min_count", self.appearance_min_count, 1)
        _finite("appearance_weight", self.appearance_weight)
        _finite("appearance_gate", self.appearance_gate, 0.0, 2.0)
        _finite("appearance_match", self.appearance_match, 0.0, 2.0)
        _finite("appearance_radius_max", self.appearance_radius_max)
        _count("appearance_conflicts", self.appearance_conflicts, 1)
        _count("appearance_release_count", self.appearance_release_count, 1)
        _interval("laser_range", self.laser_range)
        _interval("rgbd_range", self.rgbd_range)
        _count("confirm_hits", self.confirm_hits, 1)
        _count("confirm_window", self.confirm_window, 1)
        if self.confirm_hits > self.confirm_window:
            raise ConfigError(
                "confirm_hits",
                f"must be <= confirm_window ({self.confirm_window}), got {self.confirm_hits}",
            )
        for name in (
            "tentative_max_misses",
            "max_misses",
            "max_misses_mature",
            "target_max_misses",
        ):
            _count(name, getattr(self, name), 1)
        if self.max_coast_mature < self.max_coast:
            raise ConfigError(
                "max_coast_mature",
                "target_max_coast",
                f"must be >= max_coast ({self.max_coast}), got {self.max_coast_mature}",
            )
        if self.reacquire_radius_max < self.select_radius:
            raise ConfigError(
                "reacquire_radius_max",
                f"must be >= select_radius ({self.select_radius}), got {self.reacquire_radius_max}",
            )


@dataclass(frozen=True)
class NaiveConfig:
    gate_distance: float = 0.75
    fuse_distance: float = 0.3
    confirm_hits: int = 2
    max_misses: int = 1
    select_radius: float = 1.0

    def __post_init__(self) -> None:
        for name in ("gate_distance", "select_radius"):
            _positive(name, getattr(self, name))
        _finite("fuse_distance", self.fuse_distance)
        _count("confirm_hits", self.confirm_hits, 1)
        _count("max_misses", self.max_misses, 0)


Algorithm = Literal["tracker", "naive"]


@dataclass(frozen=True)
class PerceptionServiceConfig:
    """The live service's input handling (services/perception/inputs.py).

    parameter            default          why
    algorithm            "tracker"        or "naive", the baseline
    sensors              (laser, rgbd)    the sensor frames one tracks message waits for
    frame_wait           0.05 s           wall time a frame waits for its other sensors and
                                          odometry before it goes without them (half a
                                          10 Hz period: late is worse than incomplete)
    sensor_timeout       1.0 s            a sensor unheard this long is not waited for
    max_lag              0.5 s            a message this far behind the newest stamp is
                                          stale: dropped and counted
    reset_jump           5.0 s            stamps this far back are a new clock (the sim
                                          restarted): the tracker starts again
    odom_max_gap         0.25 s           odometry this far from a frame's stamp is counted
                                          (the frame still goes, with the nearest pose)
    odom_jump            1.0 (m or rad)   odometry that jumps this far between two
                                          messages was re-initialised: tracks restart
    max_detections       200              a frame with more is malformed (no room holds
                                          that many people; a broken driver might)
    max_coordinate       50.0 m           a detection farther is malformed and dropped
    max_pending          8                frames held at once waiting for their sensors
    """

    algorithm: Algorithm = "tracker"
    sensors: tuple[str, ...] = ("laser", "rgbd")
    frame_wait: float = 0.05
    sensor_timeout: float = 1.0
    max_lag: float = 0.5
    reset_jump: float = 5.0
    odom_max_gap: float = 0.25
    odom_jump: float = 1.0
    max_detections: int = 200
    max_coordinate: float = 50.0
    max_pending: int = 8
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    naive: NaiveConfig = field(default_factory=NaiveConfig)

    def __post_init__(self) -> None:
        if self.algorithm not in ("tracker", "naive"):
            raise ConfigError("algorithm", f"must be tracker or naive, got {self.algorithm!r}")
        if not self.sensors or not set(self.sensors) <= {"laser", "rgbd"}:
            raise ConfigError("sensors", f"must be some of laser, rgbd, got {self.sensors!r}")
        for name in ("frame_wait", "sensor_timeout", "max_lag", "reset_jump", "odom_max_gap"):
            _finite(name, getattr(self, name))
        _positive("odom_jump", self.odom_jump)
        _positive("max_coordinate", self.max_coordinate)
        _count("max_detections", self.max_detections, 1)
        _count("max_pending", self.max_pending, 1)
        if self.reset_jump <= self.max_lag:
            raise ConfigError(
                "reset_jump", f"must be > max_lag ({self.max_lag}), got {self.reset_jump}"
            )
