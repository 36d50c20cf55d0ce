"""The expert pilot's configuration: every knob with its default and the reason for it."""

from __future__ import annotations

import math
from dataclasses import dataclass

#: The socially unacceptable actions the Wizard of Oz can perform (feature-relevance §2.2).
WIZARD_ACTIONS: tuple[str, ...] = ("too_close", "too_fast", "cut_through", "turn_away")


@dataclass(frozen=True)
class PilotConfig:
    """The demonstrator's parameters. Distances in metres, angles in radians, times in s."""

    # --- The base (the telepresence robot's own limits; the pilot never asks for more).
    #: Forward speed limit of the base (services.sim.world.RobotLimits, which the stepper
    #: and the evaluation copy in): a brisk walk, so that it can follow walkers.
    v_max: float = 1.2
    #: Reverse speed limit (negative): the base backs up slowly.
    v_min: float = -0.2
    #: Turn-rate limit of the base.
    omega_max: float = 1.2
    #: Linear acceleration limit: commands ramp no faster, so the labels are feasible.
    accel: float = 0.6
    #: Linear deceleration limit: the base brakes twice as hard as it speeds up.
    decel: float = 1.2
    #: Angular acceleration limit, for the same reason.
    angular_accel: float = 2.5
    #: Control period: the robot's 10 Hz control and recording rate (DBSoC §II-C).
    dt: float = 0.1

    # --- The pose controller: turn towards, drive, then align.
    #: Speed per metre of remaining distance near the goal (farther out a braking curve
    #: rules): the last third of a metre is a smooth approach.
    k_rho: float = 1.5
    #: Least speed while driving onto a goal, and least turn rate while aligning: the
    #: stick is pushed until the goal is reached, so the tail does not take seconds.
    creep_speed: float = 0.06
    creep_turn: float = 0.3
    #: Turn rate per radian of bearing error while driving; with a ~0.3 s loop delay a
    #: gain under ~1.6 keeps the heading from ringing.
    k_alpha: float = 1.5
    #: Turn rate per radian of final-heading error when aligning on the spot.
    k_theta: float = 2.0
    #: Bearing error beyond which the pilot turns on the spot before driving (57°); inside
    #: it, speed fades in as the bearing error closes.
    drive_cone: float = math.radians(57.0)
    #: Within this distance of the goal the pilot stops driving and only aligns.
    arrive_radius: float = 0.06
    #: It drives again only once pushed this far off: hysteresis, no dithering at the goal.
    leave_radius: float = 0.22
    #: Final-heading error it accepts and stops turning at (2°).
    align_tolerance: float = math.radians(2.0)
    #: Heading error that makes it re-align once aligned (6°): hysteresis again.
    realign_tolerance: float = math.radians(6.0)
    #: A goal behind and this close is reached by backing up, not by turning round.
    reverse_distance: float = 0.5
    #: Deceleration the pilot plans its stops with: under the base's limit, a margin.
    brake_decel: float = 0.4

    # --- Around people.
    #: Speed allowed with someone this close (centre to centre: bodies 0.25 m apart)...
    slow_distance: float = 0.8
    #: ...rising linearly to full speed with nobody closer than this.
    free_distance: float = 2.0
    #: The speed near people: a slow stroll.
    slow_speed: float = 0.4
    #: The pilot's own top speed on its way to a pose (group, approach), with nobody
    #: near: a slow walking pace, as a pilot drives among conversations, whatever the
    #: base could do. Only following a walking pair (matching their pace) or a
    #: deliberate "too fast" goes beyond it, up to v_max.
    cruise_speed: float = 0.6
    #: Paths keep this far (centre to centre) from people: 0.55 m of bodies, 0.35 m of space.
    path_clearance: float = 0.9
    #: Paths keep this far outside an o-space's members: the same body + space margin.
    ospace_clearance: float = 0.9
    #: Braking keeps at least this gap between the robot's body and anyone's.
    collision_margin: float = 0.12
    #: ...and this much from a furniture leg's: a leg never steps into the robot's way,
    #: so the room kept for a person who might is not needed. With the larger margin the
    #: brake held the follower to a crawl beside the legs it went round (issue 3).
    furniture_margin: float = 0.05
    #: Deceleration the last-moment brake counts on: 70 % of the base's, a margin.
    emergency_decel: float = 0.84
    #: How hard a person ahead may stop (m/s²), for following close behind a walker.
    person_decel: float = 1.0
    #: Room walls and clutter: the robot's centre stays this far inside (its radius + 0.2).
    wall_margin: float = 0.5
    #: Paths keep this far from a furniture leg: the robot's radius, the leg's, 0.15 m.
    clutter_clearance: float = 0.5

    # --- The group task (DBSoC §II-A).
    #: Distance from everyone at the chosen pose: social (proxemic) distance, as the
    #: paper's hard-coded controller uses.
    social_distance: float = 1.3
    #: O-space radius assumed when facings cannot fix the centre (a lone target, parallel
    #: facings): half of the 1.3 m social distance.
    prior_radius: float = 0.65
    #: Angular step of the candidate poses around the o-space (5°).
    candidate_step: float = math.radians(5.0)
    #: How much farther out than the members' circle the pilot will stand to keep the
    #: social distance; beyond it a spot counts as unusable.
    max_ring_offset: float = 1.2
    #: Penalty (rad of gap per metre) on standing farther out than the members' circle.
    ring_offset_cost: float = 0.5
    #: Penalty (rad of gap per metre) on the travel to a candidate: of two equal gaps a
    #: person takes the nearer.
    travel_cost: float = 0.04
    #: A new spot must beat the current one by this much gap (30°) to be worth moving to.
    replan_margin: float = math.radians(30.0)
    #: The goal is bad once a member stands within this angle of it around the centre.
    min_gap_angle: float = math.radians(25.0)
    #: The goal is bad once it is this far off the radius the group now needs.
    radius_tolerance: float = 0.3
    #: The goal is bad once someone stands this much closer than the social distance.
    clearance_tolerance: float = 0.15
    #: Time constant smoothing the o-space estimate: people sway, a pilot does not chase it.
    centre_smoothing: float = 0.5
    #: How often the pilot looks around for a much better spot.
    scan_period: float = 0.5
    #: The group counts as re-formed once nobody in it has walked for this long; until
    #: then the pilot holds its spot (re-planning on a half-formed group would chase it).
    group_settle_time: float = 1.0
    #: How far the pilot steps back out of the circle when a re-forming member walks at
    #: its spot: half a stride more than the social distance needs.
    make_way_distance: float = 0.6
    #: People moving faster than this are walking: their heading says nothing of the o-space.
    walking_speed: float = 0.3

    # --- The follow task (DBSoC §II-B).
    #: Distance kept from the pair's centre: the social distance.
    follow_distance: float = 1.3
    #: Speed per metre of distance error, on top of matching the pair's speed.
    k_follow: float = 0.9
    #: Time constant smoothing the pair's velocity, as an eye judges walking speed.
    pair_velocity_smoothing: float = 0.4
    #: How far ahead (s) the follower steers for the pair's centre: they walk on while the
    #: robot reacts and speeds up, so aiming where they will be halves the lag.
    follow_lead: float = 0.5
    #: The follower goes round furniture and standing people once this close to them
    #: (farther out the pair's path may yet lead elsewhere).
    detour_horizon: float = 2.0
    #: Going round that turns the robot more than this from the pair (who would leave the
    #: picture) is put off: it backs away, facing them, until going round takes a smaller
    #: turn, or they are farther than `detour_patience`, a metre inside the camera's
    #: 4.5 m depth range (out of range goes the pair anyway then). 3.5 m: with the brake
    #: no longer holding it beside legs, 1 follow episode of 400 (seeds 0-7) was out of
    #: range > 2 s, against 5 at 3.0 m, 2 at 4.0 m and 13 at 2.0 m.
    detour_look_limit: float = math.radians(20.0)
    detour_patience: float = 3.5
    #: Which side the follower goes round a leg (or someone standing) on is judged by how
    #: far the line of sight to the pair turns over this look-ahead (s): going round on
    #: the outside of their turn brings the leg between the robot and them a second later,
    #: as in the follow episodes out of range for more than 2 s at 7792d3a (23 of 6400 on
    #: seeds 0-127; 8 with it, at 5b50192). 0 judges by where the line of sight points now.
    detour_side_lookahead: float = 1.5
    #: The least turn of the line of sight over the look-ahead for its inside to count.
    detour_side_turn: float = math.radians(10.0)
    #: Going round on the outside of their turn costs as much as this much more turn. A
    #: turn off them to the inside is not put off (by backing away) while it is no more
    #: than the line of sight's turn plus `detour_look_limit`: the camera is going there.
    detour_inside_cost: float = math.radians(60.0)
    #: The front camera's field of view, which the follower keeps the pair in (RGB-D, 58°).
    camera_fov: float = math.radians(58.0)
    #: Closest the follower comes to either of the pair (centre to centre): with one
    #: walking behind the other, it stays farther back rather than tailgate.
    follow_clearance: float = 1.0
    #: Bearing error beyond which the follower turns before driving on (70°): wide, so it
    #: keeps moving through the pair's turns.
    follow_cone: float = math.radians(70.0)

    # --- The approach task (feature-relevance §2.1).
    #: Distance in front of the target at which the robot stops, facing them.
    approach_distance: float = 1.2
    #: Pause in front of the target before returning.
    wait_time: float = 3.0
    #: Distance at which a waypoint counts as passed (the last one is held exactly).
    waypoint_radius: float = 0.3

    # --- Human imperfection (a teleoperator, not a controller).
    #: Reaction delay range (per episode, uniform): commands act on what the pilot saw
    #: this long ago, the visuo-motor delay of joystick teleoperation.
    reaction_delay_min: float = 0.2
    reaction_delay_max: float = 0.3
    #: Share of its own delay the pilot leads the robot by (steering where the robot will
    #: be, from its current motion): practised pilots anticipate, but not perfectly.
    anticipation: float = 0.8
    #: Joystick noise, standard deviation at full deflection: a hand is never still.
    noise_v: float = 0.02
    noise_omega: float = 0.06
    #: Its time constant: low-pass noise wanders like a hand, it does not buzz.
    noise_tau: float = 0.4
    #: Chance that the pilot brakes late on a goal and overshoots it.
    overshoot_prob: float = 0.25
    #: How far past the goal a late brake carries it (uniform between the two).
    overshoot_min: float = 0.08
    overshoot_max: float = 0.2

    # --- Wizard of Oz (feature-relevance §2.2): deliberate bad behaviour.
    #: Bad actions started per minute on average (Poisson); 0 is off.
    wizard_rate: float = 0.0
    #: Duration of one bad action (uniform between the two).
    wizard_duration_min: float = 3.0
    wizard_duration_max: float = 6.0
    #: Calm time after a bad action before another may start, so that good behaviour
    #: separates the labelled episodes of bad behaviour.
    wizard_cooldown: float = 5.0
    #: Which bad actions may be drawn.
    wizard_actions: tuple[str, ...] = WIZARD_ACTIONS
    #: "too_close" distance, centre to centre: bodies 0.15 m apart, an intrusion without a
    #: collision (0.55 m of radii; the brake holds 0.12 m anyway).
    wizard_close_distance: float = 0.7

    def __post_init__(self) -> None:
        checks = {
            "v_min <= 0 < v_max": self.v_min <= 0.0 < self.v_max,
            "omega_max > 0": self.omega_max > 0,
            "accelerations > 0": min(
                self.accel,
                self.decel,
                self.angular_accel,
                self.brake_decel,
                self.emergency_decel,
                self.person_decel,
            )
            > 0,
            "dt > 0": self.dt > 0,
            "arrive_radius < leave_radius": 0 < self.arrive_radius < self.leave_radius,
            "align_tolerance < realign_tolerance": 0
            < self.align_tolerance
            < self.realign_tolerance,
            "slow_distance < free_distance": self.slow_distance < self.free_distance,
            "0 <= furniture_margin <= collision_margin": 0
            <= self.furniture_margin
            <= self.collision_margin,
            "0 < slow_speed <= cruise_speed": 0 < self.slow_speed <= self.cruise_speed,
            "0 <= reaction_delay_min <= reaction_delay_max": 0
            <= self.reaction_delay_min
            <= self.reaction_delay_max,
            "noise_v, noise_omega >= 0": min(self.noise_v, self.noise_omega) >= 0,
            "noise_tau > 0": self.noise_tau > 0,
            "0 <= anticipation <= 1": 0 <= self.anticipation <= 1,
            "0 <= overshoot_prob <= 1": 0 <= self.overshoot_prob <= 1,
            "0 <= overshoot_min <= overshoot_max": 0 <= self.overshoot_min <= self.overshoot_max,
            "wizard_rate >= 0": self.wizard_rate >= 0,
            "0 < wizard_duration_min <= wizard_duration_max": 0
            < self.wizard_duration_min
            <= self.wizard_duration_max,
            "candidate_step > 0": self.candidate_step > 0,
            "detour_side_lookahead, detour_side_turn, detour_inside_cost >= 0": min(
                self.detour_side_lookahead, self.detour_side_turn, self.detour_inside_cost
            )
            >= 0,
        }
        failed = [name for name, ok in checks.items() if not ok]
        if failed:
            raise ValueError(f"PilotConfig: need {'; '.join(failed)}")
        unknown = sorted(set(self.wizard_actions) - set(WIZARD_ACTIONS))
        if unknown:
            known = ", ".join(WIZARD_ACTIONS)
            raise ValueError(f"PilotConfig.wizard_actions: unknown {unknown} (known: {known})")
