"""Top-down video of a recording: `telesocial render F.mcap --out F.mp4|F.webm|F.gif`.

One picture per `sim/truth` frame (a recording without truth has no robot pose
to place anything with, so it cannot be rendered): the room, people coloured by
role, each group's o-space, the robot with its heading and RGB-D field of view,
the sensors' detections (laser crosses, RGB-D dots), perception's tracks with
their velocity, the base and pilot commands (text and the arc the command
drives in 2 s), the expert's goal pose, the wizard action, recent trial events, time
and episode.

Everything is matched by header stamp (sim time): each frame shows, per topic,
the latest message stamped at or before the truth stamp, and nothing older than
`max_age` (a stale detection drawn where the robot no longer is would mislead).
Robot-frame data (detections, tracks) go to the world with the truth robot pose
at *their own* stamp. Stamps are taken to increase through the file, as the sim
clock does across episodes.

The room's size and its clutter come from SimTruth (`--room W D` overrides the
size); the view grows to show anyone standing outside the walls.

Video is VP8 in WebM or VP9 in MP4, which browsers play, through cv2.VideoWriter;
GIF through Pillow with one fixed palette, so colours do not flicker from frame
to frame. A GIF keeps its frames (palette images, compressed as differences) in
memory until the end: fine for minutes, use video for long recordings. The text
panel has a band of its own above the room and the legend one below it, so
neither covers the scene; the camera's wedge stops at the walls.
"""

from __future__ import annotations

import argparse
import bisect
import logging
import math
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from schemas.errors import SchemaError
from schemas.mcap_io import McapReader, rejections_line
from schemas.messages import Detections, Message, SimTruth, Tracks, TrialEvent, Twist
from services.sim.sensors import RgbdConfig
from services.sim.state import RobotState

log = logging.getLogger(__name__)

TOPICS = (
    "sim/truth",
    "sensors/laser",
    "sensors/rgbd",
    "perception/tracks",
    "pilot/cmd_vel",
    "base/cmd_vel",
    "trial/event",
)

# Colours are BGR (OpenCV's order).
Colour = tuple[int, int, int]
OUTSIDE: Colour = (205, 205, 205)
FLOOR: Colour = (240, 240, 240)
WALL: Colour = (40, 40, 40)
TEXT: Colour = (20, 20, 20)
ROBOT_COLOUR: Colour = (200, 110, 0)
ROBOT_HEADING: Colour = (90, 40, 0)
ROLE_COLOURS: dict[str, Colour] = {
    "target": (40, 40, 220),
    "member": (0, 150, 255),
    "bystander": (150, 150, 150),
    "confederate": (170, 60, 170),
    "walker": (60, 170, 60),
}
PERSON_EDGE: Colour = (60, 60, 60)
OSPACE: Colour = (120, 200, 255)
FOV: Colour = (250, 215, 160)
LASER: Colour = (0, 0, 140)
RGBD: Colour = (180, 170, 0)
TRACK: Colour = (110, 90, 0)
GOAL: Colour = (0, 170, 200)
BASE_CMD: Colour = (30, 30, 30)
PILOT_CMD: Colour = (200, 0, 200)
COLLISION: Colour = (0, 0, 255)
_NAMED = (
    OUTSIDE, FLOOR, WALL, TEXT, ROBOT_COLOUR, ROBOT_HEADING, *ROLE_COLOURS.values(),
    PERSON_EDGE, OSPACE, FOV, LASER, RGBD, TRACK, GOAL, BASE_CMD, PILOT_CMD, COLLISION,
)  # fmt: skip

PERSON_RADIUS = 0.25  # m: SimTruth does not carry radii; the Person default
ROBOT_RADIUS = RobotState(0.0, 0.0, 0.0).radius
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_EPS = 1e-6  # s: a message stamped "at" the truth stamp, after a JSON round trip
HEADER_LINES = 6  # the text panel: time, base and pilot commands, wizard, event, collision
LINE_PX = 17
HEADER_PX = HEADER_LINES * LINE_PX + 6
LEGEND_PX = 44  # two rows: who is who, and what each mark is


def _legend(img: np.ndarray, top: int) -> None:
    """Roles, then every mark the frame draws, in the band below the room."""
    size = 0.36
    row1 = [(role, "dot", colour) for role, colour in ROLE_COLOURS.items()] + [
        ("robot", "dot", ROBOT_COLOUR)
    ]
    row2 = [
        ("laser", "cross", LASER),
        ("RGB-D", "small", RGBD),
        ("track (bold: target)", "ring", TRACK),
        ("expert goal", "goal", GOAL),
        ("o-space", "dot", OSPACE),
        ("camera", "dot", FOV),
        ("base cmd", "line", BASE_CMD),
        ("pilot cmd", "line", PILOT_CMD),
    ]
    for row, entries in enumerate((row1, row2)):
        x, y = 6, top + 16 + row * 20
        for label, mark, colour in entries:
            (w, h), _ = cv2.getTextSize(label, _FONT, size, 1)
            if x + w + 18 > img.shape[1]:
                break  # a narrow render: the rest would not fit
            centre = (x + 5, y - h // 2)
            if mark == "dot":
                cv2.circle(img, centre, 5, colour, -1, cv2.LINE_AA)
            elif mark == "small":
                cv2.circle(img, centre, 3, colour, -1, cv2.LINE_AA)
            elif mark == "ring":
                cv2.circle(img, centre, 5, colour, 2, cv2.LINE_AA)
            elif mark == "cross":
                cv2.drawMarker(img, centre, colour, cv2.MARKER_TILTED_CROSS, 9, 2, cv2.LINE_AA)
            elif mark == "goal":
                cv2.circle(img, centre, 5, colour, 2, cv2.LINE_AA)
                cv2.line(img, centre, (centre[0] + 7, centre[1]), colour, 2, cv2.LINE_AA)
            else:
                cv2.line(img, (x, centre[1]), (x + 10, centre[1]), colour, 3, cv2.LINE_AA)
            cv2.putText(img, label, (x + 13, y), _FONT, size, TEXT, 1, cv2.LINE_AA)
            x += w + 24


@dataclass(frozen=True)
class RenderOptions:
    episode: int | None = None
    fps: float = 10.0
    size: int = 600
    frames_dir: Path | None = None
    #: Width and depth of the room; None: as the recording's truth says.
    room: tuple[float, float] | None = None
    #: Seconds after which a topic's latest message is no longer drawn.
    max_age: float = 0.5
    #: Seconds a trial event stays on screen.
    event_seconds: float = 3.0
    #: Seconds of the command arc drawn ahead of the robot.
    command_horizon: float = 2.0
    fov_deg: float = RgbdConfig().fov_deg
    fov_range: float = RgbdConfig().range_max
    #: Only this robot's channels, for a file that holds several.
    robot: str | None = None
    #: Fail on an undecodable record instead of skipping (and counting) it.
    strict: bool = False


@dataclass(frozen=True)
class View:
    """World metres to image pixels: y up in the world is up in the picture."""

    x0: float
    y0: float
    scale: float  # pixels per metre
    width: int
    height: int
    margin: int
    #: Bands above and below the square scene: the text panel and the legend, so that
    #: neither covers any of the room.
    top: int = 0
    bottom: int = 0

    @classmethod
    def fit(
        cls,
        size: int,
        bounds: tuple[float, float, float, float],
        margin: int = 12,
        top: int = 0,
        bottom: int = 0,
    ) -> View:
        x0, y0, x1, y1 = bounds
        span = max(x1 - x0, y1 - y0, 1e-3)
        return cls(
            x0, y0, (size - 2 * margin) / span, size, size + top + bottom, margin, top, bottom
        )

    def px(self, x: float, y: float) -> tuple[int, int]:
        """The pixel (column, row) of a world point."""
        u = self.margin + (x - self.x0) * self.scale
        v = self.height - self.bottom - self.margin - (y - self.y0) * self.scale
        return round(u), round(v)

    def length(self, metres: float) -> int:
        return max(1, round(metres * self.scale))


@dataclass
class RenderSummary:
    out: Path
    frames: int
    episodes: list[int]
    start: float
    end: float
    counts: dict[str, int]
    #: Undecodable records skipped, per topic.
    rejected: dict[str, int]
    view: View
    seconds: float
    frames_dir: Path | None = None

    def line(self) -> str:
        shown = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items()) if v)
        return (
            f"render: {self.frames} frames, t {self.start:.1f}-{self.end:.1f} s,"
            f" episodes {_ranges(self.episodes)} -> {self.out} in {self.seconds:.1f} s"
            f" ({shown}); {rejections_line(self.rejected)}"
        )


def _ranges(values: Sequence[int]) -> str:
    if not values:
        return "-"
    return f"{values[0]}" if values[0] == values[-1] else f"{values[0]}-{values[-1]}"


class _Timeline:
    """One topic's messages sorted by header stamp, for 'latest at or before t'."""

    def __init__(self, messages: list[Message]) -> None:
        self.messages = sorted(messages, key=lambda m: m.header.stamp)  # type: ignore[attr-defined]
        self.stamps = [m.header.stamp for m in self.messages]  # type: ignore[attr-defined]

    def at(self, t: float, max_age: float = math.inf) -> Any | None:
        k = bisect.bisect_right(self.stamps, t + _EPS) - 1
        if k < 0 or t - self.stamps[k] > max_age:
            return None
        return self.messages[k]


def load(
    path: str | Path, robot: str | None = None, strict: bool = False
) -> tuple[dict[str, list[Message]], dict[str, int]]:
    """Every message of the rendered topics, by topic; and the bad records skipped, by topic."""
    by_topic: dict[str, list[Message]] = {t: [] for t in TOPICS}
    with McapReader(path, errors="raise" if strict else "skip") as reader:
        for recorded in reader.iter(TOPICS, robot=robot):
            by_topic[recorded.topic].append(recorded.message)
        return by_topic, dict(sorted(reader.rejected_by_topic.items()))


def _bounds(truths: Sequence[SimTruth], room: tuple[float, float]) -> tuple[float, ...]:
    """The room, grown to hold every robot and person position, plus a little air."""
    xs = [0.0, room[0]] + [t.robot.x for t in truths] + [p.x for t in truths for p in t.people]
    ys = [0.0, room[1]] + [t.robot.y for t in truths] + [p.y for t in truths for p in t.people]
    pad = 0.4
    return min(xs) - pad, min(ys) - pad, max(xs) + pad, max(ys) + pad


def _to_world(pose: Any, x: float, y: float) -> tuple[float, float]:
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    return pose.x + c * x - s * y, pose.y + s * x + c * y


def _arc(x: float, y: float, theta: float, v: float, omega: float, horizon: float) -> np.ndarray:
    """World points of the path (v, omega) drives from a pose over `horizon` seconds."""
    t = np.linspace(0.0, horizon, 16)
    if abs(omega) < 1e-6:
        return np.column_stack((x + v * t * math.cos(theta), y + v * t * math.sin(theta)))
    heading = theta + omega * t
    r = v / omega
    return np.column_stack(
        (x + r * (np.sin(heading) - math.sin(theta)), y - r * (np.cos(heading) - math.cos(theta)))
    )


def _arrow_head(
    img: np.ndarray, tail: np.ndarray, tip: np.ndarray, view: View, colour: Colour, width: int
) -> None:
    """A fixed-size head at `tip`, pointing away from `tail` (world points)."""
    dx, dy = float(tip[0] - tail[0]), float(tip[1] - tail[1])
    if math.hypot(dx, dy) < 1e-9:
        return
    angle = math.atan2(dy, dx)
    end = view.px(float(tip[0]), float(tip[1]))
    barb = 8 / view.scale  # 8 pixels, in metres
    for side in (-1, 1):
        a = angle + math.pi + side * 0.5
        corner = view.px(float(tip[0]) + barb * math.cos(a), float(tip[1]) + barb * math.sin(a))
        cv2.line(img, end, corner, colour, width, cv2.LINE_AA)


class Painter:
    """Draws one frame; the static floor and walls are drawn once."""

    def __init__(
        self, view: View, options: RenderOptions, room: tuple[float, float], clutter: Sequence[Any]
    ) -> None:
        self.view = view
        self.options = options
        base = np.full((view.height, view.width, 3), OUTSIDE, dtype=np.uint8)
        w, d = room
        cv2.rectangle(base, view.px(0, d), view.px(w, 0), FLOOR, -1)
        inside = np.zeros((view.height, view.width), dtype=np.uint8)
        cv2.rectangle(inside, view.px(0, d), view.px(w, 0), 255, -1)
        self.inside = inside > 0
        cv2.rectangle(base, view.px(0, d), view.px(w, 0), WALL, 2, cv2.LINE_AA)
        _legend(base, view.height - view.bottom)
        for leg in clutter:  # static: furniture legs, the laser's false positives
            x, y = view.px(leg.x, leg.y)
            cv2.rectangle(base, (x - 3, y - 3), (x + 3, y + 3), WALL, -1)
        self.base = base

    def frame(
        self,
        truth: SimTruth,
        *,
        laser: Detections | None,
        rgbd: Detections | None,
        tracks: Tracks | None,
        base_cmd: Twist | None,
        pilot_cmd: Twist | None,
        event: TrialEvent | None,
        pose_at: Callable[[float], Any],
        index: int,
        total: int,
    ) -> np.ndarray:
        img = self.base.copy()
        view, opt = self.view, self.options
        robot = truth.robot
        self._overlays(img, truth)
        if truth.goal is not None:
            self._goal(img, truth.goal)
        for p in truth.people:
            colour = ROLE_COLOURS.get(p.role, ROLE_COLOURS["bystander"])
            centre = view.px(p.x, p.y)
            cv2.circle(img, centre, view.length(PERSON_RADIUS), colour, -1, cv2.LINE_AA)
            cv2.circle(img, centre, view.length(PERSON_RADIUS), PERSON_EDGE, 1, cv2.LINE_AA)
            nose = view.px(
                p.x + PERSON_RADIUS * math.cos(p.theta), p.y + PERSON_RADIUS * math.sin(p.theta)
            )
            cv2.line(img, centre, nose, PERSON_EDGE, 1, cv2.LINE_AA)
        if tracks is not None:
            self._tracks(img, tracks, pose_at(tracks.header.stamp))
        if laser is not None:
            pose = pose_at(laser.header.stamp)
            for det in laser.detections:
                u = view.px(*_to_world(pose, det.x, det.y))
                cv2.drawMarker(img, u, LASER, cv2.MARKER_TILTED_CROSS, 9, 2, cv2.LINE_AA)
        if rgbd is not None:
            pose = pose_at(rgbd.header.stamp)
            for det in rgbd.detections:
                cv2.circle(img, view.px(*_to_world(pose, det.x, det.y)), 4, RGBD, -1, cv2.LINE_AA)
        centre = view.px(robot.x, robot.y)
        cv2.circle(img, centre, view.length(ROBOT_RADIUS), ROBOT_COLOUR, -1, cv2.LINE_AA)
        nose = view.px(
            robot.x + 1.3 * ROBOT_RADIUS * math.cos(robot.theta),
            robot.y + 1.3 * ROBOT_RADIUS * math.sin(robot.theta),
        )
        cv2.line(img, centre, nose, ROBOT_HEADING, 2, cv2.LINE_AA)
        # The executed command thick, the pilot's thin on top: both show when they agree.
        for cmd, colour, width in ((base_cmd, BASE_CMD, 3), (pilot_cmd, PILOT_CMD, 1)):
            if cmd is not None:
                path = _arc(robot.x, robot.y, robot.theta, cmd.v, cmd.omega, opt.command_horizon)
                pts = np.array([view.px(x, y) for x, y in path], dtype=np.int32)
                cv2.polylines(img, [pts], False, colour, width, cv2.LINE_AA)
                _arrow_head(img, path[-2], path[-1], view, colour, width)
                if abs(cmd.omega) > 0.05:
                    self._turn(img, robot, cmd.omega * opt.command_horizon, colour, width)
        self._text(img, truth, base_cmd, pilot_cmd, event, index, total)
        return img

    def _turn(self, img: np.ndarray, robot: Any, turn: float, colour: Colour, width: int) -> None:
        """An arc around the robot, as far as the command turns it in the horizon:
        the command's rotation shows even when it turns on the spot."""
        view = self.view
        turn = max(-1.5 * math.pi, min(1.5 * math.pi, turn))
        a = robot.theta + np.linspace(0.0, turn, 12)
        r = 1.6 * ROBOT_RADIUS
        path = np.column_stack((robot.x + r * np.cos(a), robot.y + r * np.sin(a)))
        pts = np.array([view.px(x, y) for x, y in path], dtype=np.int32)
        cv2.polylines(img, [pts], False, colour, width, cv2.LINE_AA)
        _arrow_head(img, path[-2], path[-1], view, colour, width)

    def _overlays(self, img: np.ndarray, truth: SimTruth) -> None:
        """Translucent o-spaces and the RGB-D wedge, blended in one pass."""
        view, opt = self.view, self.options
        layer = img.copy()
        robot = truth.robot
        half = opt.fov_deg / 2
        # OpenCV angles run clockwise in the image (rows grow downwards).
        heading = -math.degrees(robot.theta)
        axes = (view.length(opt.fov_range), view.length(opt.fov_range))
        # The camera sees no further than the walls: the wedge is cut at the room.
        wedge = np.zeros(img.shape[:2], dtype=np.uint8)
        cv2.ellipse(wedge, view.px(robot.x, robot.y), axes, heading, -half, half, 255, -1)
        layer[(wedge > 0) & self.inside] = FOV
        groups: dict[int, list[tuple[float, float]]] = {}
        for p in truth.people:
            if p.group is not None:
                groups.setdefault(p.group, []).append((p.x, p.y))
        for members in groups.values():
            if len(members) < 2:
                continue
            cx = sum(x for x, _ in members) / len(members)
            cy = sum(y for _, y in members) / len(members)
            ring = sum(math.hypot(x - cx, y - cy) for x, y in members) / len(members)
            # The o-space is the free circle inside the members' ring.
            radius = max(ring - PERSON_RADIUS, 0.1)
            cv2.circle(layer, view.px(cx, cy), view.length(radius), OSPACE, -1, cv2.LINE_AA)
        cv2.addWeighted(layer, 0.55, img, 0.45, 0.0, dst=img)
        for members in groups.values():
            if len(members) >= 2:
                cx = sum(x for x, _ in members) / len(members)
                cy = sum(y for _, y in members) / len(members)
                cv2.drawMarker(img, view.px(cx, cy), (0, 110, 200), cv2.MARKER_CROSS, 8, 1)

    def _goal(self, img: np.ndarray, goal: Any) -> None:
        view = self.view
        centre = view.px(goal.x, goal.y)
        cv2.circle(img, centre, view.length(ROBOT_RADIUS), GOAL, 2, cv2.LINE_AA)
        tip = view.px(
            goal.x + 1.6 * ROBOT_RADIUS * math.cos(goal.theta),
            goal.y + 1.6 * ROBOT_RADIUS * math.sin(goal.theta),
        )
        cv2.arrowedLine(img, centre, tip, GOAL, 2, cv2.LINE_AA, tipLength=0.35)

    def _tracks(self, img: np.ndarray, tracks: Tracks, pose: Any) -> None:
        view = self.view
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        for track in tracks.tracks:
            x, y = _to_world(pose, track.x, track.y)
            centre = view.px(x, y)
            target = track.is_target or track.id == tracks.target_id
            colour = TRACK
            ring = view.length(PERSON_RADIUS + 0.08)
            cv2.circle(img, centre, ring, colour, 3 if target else 1, cv2.LINE_AA)
            # Velocity over one second, robot frame back to the world.
            vx, vy = c * track.vx - s * track.vy, s * track.vx + c * track.vy
            cv2.line(img, centre, view.px(x + vx, y + vy), colour, 2, cv2.LINE_AA)
            label = (centre[0] + view.length(PERSON_RADIUS) + 2, centre[1] - 4)
            cv2.putText(img, str(track.id), label, _FONT, 0.4, colour, 1, cv2.LINE_AA)

    def _text(
        self,
        img: np.ndarray,
        truth: SimTruth,
        base_cmd: Twist | None,
        pilot_cmd: Twist | None,
        event: TrialEvent | None,
        index: int,
        total: int,
    ) -> None:
        lines: list[tuple[str, Colour]] = [
            (
                f"t {truth.header.stamp:7.1f} s  episode {truth.episode}  {truth.task}"
                f"  frame {index + 1}/{total}",
                TEXT,
            )
        ]
        for name, cmd, colour in (("base ", base_cmd, BASE_CMD), ("pilot", pilot_cmd, PILOT_CMD)):
            if cmd is not None:
                who = cmd.policy or cmd.source
                lines.append(
                    (f"{name} v {cmd.v:+.2f} m/s  w {cmd.omega:+.2f} rad/s  ({who})", colour)
                )
        if truth.wizard_action:
            lines.append((f"wizard: {truth.wizard_action}", TEXT))
        if event is not None:
            text = f"{event.kind}: {event.message}" if event.message else event.kind
            lines.append((f"event: {text}"[:70], TEXT))
        if truth.collision:
            lines.append(("COLLISION", COLLISION))
        # In the band above the room, which nothing of the scene is drawn in.
        y = 16
        for text, colour in lines[:HEADER_LINES]:
            cv2.putText(img, text, (7, y), _FONT, 0.42, colour, 1, cv2.LINE_AA)
            y += LINE_PX


# -- writers --------------------------------------------------------------


def _gif_palette() -> list[int]:
    """A fixed 256-colour palette: the named colours, their blends with the floor
    and the overlays, a grey ramp, and a colour cube for whatever anti-aliasing makes."""
    colours: list[tuple[int, int, int]] = []
    for b, g, r in _NAMED:
        colours.append((r, g, b))
    for base in (FLOOR, OSPACE, FOV):
        for b, g, r in _NAMED:
            colours.append(
                tuple(round(0.5 * x + 0.5 * y) for x, y in zip((r, g, b), base[::-1], strict=True))
            )  # type: ignore[arg-type]
    colours += [(v, v, v) for v in range(0, 256, 17)]
    levels = (0, 64, 128, 192, 255)
    colours += [(r, g, b) for r in levels for g in levels for b in levels]
    unique = list(dict.fromkeys(colours))[:256]
    unique += [(0, 0, 0)] * (256 - len(unique))
    return [channel for colour in unique for channel in colour]


def _write_gif(out: Path, frames: Iterator[np.ndarray], fps: float) -> int:
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - pillow is a declared dependency
        raise SystemExit("GIF output needs Pillow (pip install pillow); use .mp4") from None
    palette = Image.new("P", (1, 1))
    palette.putpalette(_gif_palette())
    count = 0

    def images() -> Iterator[Image.Image]:
        nonlocal count
        for frame in frames:
            count += 1
            rgb = Image.fromarray(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
            yield rgb.quantize(palette=palette, dither=Image.Dither.NONE)

    stream = images()
    first = next(stream, None)
    if first is None:
        return 0
    first.save(
        out,
        save_all=True,
        append_images=stream,
        duration=max(20, round(1000 / fps)),
        loop=0,
        optimize=False,
    )
    return count


#: Codecs browsers play: VP8 in WebM (every browser; about 4x faster to encode than
#: VP9 here), VP9 in MP4 (`vp09`; Chrome, Firefox, Edge). H.264 would need an encoder
#: the pip OpenCV builds do not ship, and their `mp4v` (MPEG-4 Part 2) no browser plays.
VIDEO_CODECS = {".webm": "VP80", ".mp4": "vp09"}


def _write_video(out: Path, frames: Iterator[np.ndarray], fps: float, size: tuple[int, int]) -> int:
    fourcc = VIDEO_CODECS[out.suffix.lower()]
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    if not writer.isOpened():
        raise OSError(f"cannot open a {fourcc} video writer for {out}; try .gif")
    count = 0
    try:
        for frame in frames:
            writer.write(frame)
            count += 1
    finally:
        writer.release()
    return count


# -- the render -----------------------------------------------------------


def render(
    source: str | Path,
    out: str | Path,
    options: RenderOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RenderSummary:
    """Render a recording to `out` (.mp4, .webm or .gif); `progress(done, total)` per frame.

    ValueError when there is nothing to draw (no truth, or not that episode)
    or the output format is unknown.
    """
    opt = options or RenderOptions()
    out = Path(out)
    kind = out.suffix.lower()
    if kind not in (*VIDEO_CODECS, ".gif"):
        raise ValueError(f"output {out} must end in .mp4, .webm or .gif")
    if opt.fps <= 0 or opt.size < 64:
        raise ValueError("fps must be > 0 and size >= 64 pixels")
    started = time.monotonic()
    by_topic, rejected = load(source, opt.robot, opt.strict)
    all_truth: list[SimTruth] = sorted(by_topic["sim/truth"], key=lambda m: m.header.stamp)  # type: ignore[arg-type, attr-defined]
    if not all_truth:
        raise ValueError(f"{source} has no sim/truth messages: no robot pose to draw with")
    truths = [t for t in all_truth if opt.episode is None or t.episode == opt.episode]
    if not truths:
        known = sorted({t.episode for t in all_truth})
        raise ValueError(f"{source} has no episode {opt.episode} (episodes: {_ranges(known)})")
    size = opt.size + (opt.size % 2)  # codecs want even sizes
    room = opt.room or (truths[0].width, truths[0].depth)
    view = View.fit(size, _bounds(truths, room), top=HEADER_PX, bottom=LEGEND_PX)
    painter = Painter(view, opt, room, truths[0].clutter)
    lines = {topic: _Timeline(messages) for topic, messages in by_topic.items()}
    truth_line = lines["sim/truth"]

    def pose_at(stamp: float) -> Any:
        found = truth_line.at(stamp)
        return (found or truth_line.messages[0]).robot

    def frames() -> Iterator[np.ndarray]:
        total = len(truths)
        for index, truth in enumerate(truths):
            t, age = truth.header.stamp, opt.max_age
            image = painter.frame(
                truth,
                laser=lines["sensors/laser"].at(t, age),
                rgbd=lines["sensors/rgbd"].at(t, age),
                tracks=lines["perception/tracks"].at(t, age),
                base_cmd=lines["base/cmd_vel"].at(t, age),
                pilot_cmd=lines["pilot/cmd_vel"].at(t, age),
                event=lines["trial/event"].at(t, opt.event_seconds),
                pose_at=pose_at,
                index=index,
                total=total,
            )
            if opt.frames_dir is not None:
                cv2.imwrite(str(opt.frames_dir / f"frame_{index:06d}.png"), image)
            if progress is not None:
                progress(index + 1, total)
            yield image

    if opt.frames_dir is not None:
        opt.frames_dir.mkdir(parents=True, exist_ok=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    if kind == ".gif":
        count = _write_gif(out, frames(), opt.fps)
    else:
        count = _write_video(out, frames(), opt.fps, (view.width, view.height))
    summary = RenderSummary(
        out=out,
        frames=count,
        episodes=sorted({t.episode for t in truths}),
        start=truths[0].header.stamp,
        end=truths[-1].header.stamp,
        counts={topic: len(messages) for topic, messages in by_topic.items()},
        rejected=rejected,
        view=view,
        seconds=time.monotonic() - started,
        frames_dir=opt.frames_dir,
    )
    log.debug(summary.line())
    return summary


def add_render_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="the MCAP recording")
    parser.add_argument(
        "--out", required=True, help="output: .webm (VP8, fastest), .mp4 (VP9) or .gif"
    )
    parser.add_argument("--episode", type=int, default=None, help="only this episode")
    parser.add_argument("--fps", type=float, default=10.0, help="frames per second")
    parser.add_argument("--size", type=int, default=600, help="frame width and height, pixels")
    parser.add_argument("--frames", metavar="DIR", default=None, help="also write PNG frames")
    parser.add_argument(
        "--room",
        type=float,
        nargs=2,
        default=None,
        metavar=("W", "D"),
        help="room width and depth, m (default: as sim/truth says)",
    )
    parser.add_argument(
        "--strict", action="store_true", help="fail on an undecodable record instead of skipping"
    )


def render_main(ns: argparse.Namespace) -> int:
    """The `telesocial render` subcommand."""
    options = RenderOptions(
        episode=ns.episode,
        fps=ns.fps,
        size=ns.size,
        frames_dir=None if ns.frames is None else Path(ns.frames),
        room=None if ns.room is None else tuple(ns.room),
        strict=getattr(ns, "strict", False),
    )
    last = [0.0]
    tty = sys.stderr.isatty()

    def progress(done: int, total: int) -> None:
        # A line redrawn in place on a terminal; one line every 10 s in a log.
        now = time.monotonic()
        if done == total or now - last[0] >= (1.0 if tty else 10.0):
            last[0] = now
            start = "\r" if tty else ""
            end = "" if tty and done < total else "\n"
            print(f"{start}render: {done}/{total} frames", end=end, file=sys.stderr, flush=True)

    try:
        summary = render(ns.file, ns.out, options, progress)
    except (ValueError, OSError, SchemaError) as exc:
        print(f"telesocial render: {exc}", file=sys.stderr)
        return 1
    print(summary.line())
    return 0
