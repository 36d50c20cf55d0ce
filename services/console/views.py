"""What each role sees in the console: its panels, and the topics sent to it.

The page hides what a role has no panel for, but the page is not trusted: a
browser is sent only the topics of its role's panels (a visitor's WebSocket
never carries the policy's status), and every action is checked again on the
server (actions.py).
"""

from __future__ import annotations

from schemas.topics import TOPICS
from telesocial.access import HUMAN_ROLES

#: The top-down scene: where the robot is, who is around, what the sensors saw.
SCENE_TOPICS = frozenset(
    {"base/odom", "perception/tracks", "sensors/laser", "sensors/rgbd", "sim/truth", "pilot/target"}
)
#: Topics whose every message matters (a timeline entry, a press): never coalesced.
EVENT_TOPICS = frozenset({"trial/event", "trial/feedback"})
ALL_PANELS = ("scene", "input", "policy", "safety", "teleop", "feedback", "health", "timeline")

#: role -> panels. The visitor judges the robot: the scene and the button, nothing else.
PANELS: dict[str, tuple[str, ...]] = {
    "operator": ALL_PANELS,
    "monitor": ALL_PANELS,
    "visitor": ("scene", "feedback"),
}
assert set(PANELS) == set(HUMAN_ROLES)


def topics_for(role: str) -> frozenset[str]:
    """The table topics a browser logged in with `role` is sent."""
    if role == "visitor":
        return SCENE_TOPICS
    return frozenset(TOPICS)


def sees_health(role: str) -> bool:
    """Services, rates, drops, the recorder's file: what `top` shows."""
    return "health" in PANELS.get(role, ())
