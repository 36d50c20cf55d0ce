"""The Track: how every perception module reports a person, and the helper that builds one.

The Track convention (the contract every perception module meets):

- frame: the robot frame at the message stamp (header frame "base_link"),
  x forward, y left, metres;
- `x`, `y`: the person's position in the robot frame;
- `vx`, `vy`: the person's *ground* velocity (world-frame velocity) rotated
  into the robot frame. It is not the velocity relative to the moving robot:
  a person standing still has (0, 0) however the robot drives or turns;
- `rho = hypot(x, y)`, `phi = atan2(y, x)` (0 straight ahead, positive left);
- `rho_dot`: the radial component of (vx, vy), (x·vx + y·vy) / rho;
- `phi_dot`: the tangential component divided by rho, (x·vy − y·vx) / rho²;
  so these are the person's own motion in polar form, again not the rates of
  change of rho and phi that the robot's motion adds. Both are 0 when rho is
  below `MIN_RHO` (the direction is undefined there);
- `confidence` in [0, 1] (1 for ground truth);
- `age`: seconds since the track was first seen (a person who leaves the
  range and comes back is a new track, age from 0, as a tracker would have it);
- `is_target`: the track is the pilot's primary interaction target; the
  Tracks message's `target_id` carries the same id.
"""

from __future__ import annotations

import math

from schemas.messages import Track

#: Below this range (m) the polar direction is undefined: rho_dot = phi_dot = 0.
MIN_RHO = 1e-6


def make_track(
    id: int,
    x: float,
    y: float,
    vx: float,
    vy: float,
    confidence: float,
    age: float,
    is_target: bool,
) -> Track:
    """A Track from its robot-frame Cartesian state, with the polar part computed."""
    rho = math.hypot(x, y)
    phi = math.atan2(y, x)
    if rho < MIN_RHO:
        rho_dot = phi_dot = 0.0
    else:
        rho_dot = (x * vx + y * vy) / rho
        phi_dot = (x * vy - y * vx) / (rho * rho)
    return Track(
        id=id,
        rho=rho,
        phi=phi,
        rho_dot=rho_dot,
        phi_dot=phi_dot,
        x=x,
        y=y,
        vx=vx,
        vy=vy,
        confidence=confidence,
        age=age,
        is_target=is_target,
    )
