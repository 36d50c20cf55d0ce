"""evaluation/render.py and `telesocial render`: a hand-built recording drawn to MP4, GIF, PNGs."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from evaluation.render import (
    HEADER_PX,
    LEGEND_PX,
    ROBOT_COLOUR,
    ROBOT_RADIUS,
    RenderOptions,
    render,
)
from schemas.mcap_io import McapWriter
from schemas.messages import (
    Detection,
    Detections,
    Header,
    PersonTruth,
    Pose,
    SimTruth,
    Tracks,
    TrialEvent,
    Twist,
)
from services.perception.tracks import make_track

FRAMES = 12
DT = 0.1


def robot_pose(k: int) -> tuple[float, float, float]:
    """The robot drives along y = 3 with heading +x, 0.3 m/s."""
    return 3.0 + 0.03 * k, 3.0, 0.0


def write_recording(path: Path, episodes: int = 1) -> None:
    with McapWriter(path) as writer:
        for e in range(episodes):
            for k in range(FRAMES):
                t = (e * FRAMES + k) * DT
                x, y, theta = robot_pose(k)
                people = [
                    PersonTruth(id=1, x=6.0, y=3.5, theta=math.pi, group=0, role="target"),
                    PersonTruth(id=2, x=6.5, y=2.5, theta=2.5, group=0, role="member"),
                    PersonTruth(id=3, x=2.0, y=8.0, vx=0.5, role="walker"),
                ]
                truth = SimTruth(
                    header=Header(stamp=t, seq=k, frame="world"),
                    task="group",
                    episode=e,
                    robot=Pose(x=x, y=y, theta=theta),
                    robot_v=0.3,
                    people=people,
                    target_id=1,
                    goal=Pose(x=5.0, y=3.0, theta=0.0),
                    wizard_action="approach" if k > 5 else "",
                )
                writer.write("sim/truth", truth)
                # The laser sees persons 1 and 2 (robot frame = world minus robot position).
                laser = Detections(
                    header=Header(stamp=t, seq=k),
                    sensor="laser",
                    detections=[
                        Detection(x=6.0 - x, y=0.5, confidence=0.8),
                        Detection(x=6.5 - x, y=-0.5, confidence=0.7),
                    ],
                )
                writer.write("sensors/laser", laser)
                rgbd = Detections(
                    header=Header(stamp=t, seq=k),
                    sensor="rgbd",
                    detections=[Detection(x=6.0 - x, y=0.5, confidence=0.9)],
                )
                writer.write("sensors/rgbd", rgbd)
                tracks = Tracks(
                    header=Header(stamp=t, seq=k),
                    tracks=[make_track(1, 6.0 - x, 0.5, 0.0, 0.0, 1.0, k * DT, True)],
                    target_id=1,
                )
                writer.write("perception/tracks", tracks)
                writer.write(
                    "pilot/cmd_vel",
                    Twist(header=Header(stamp=t, seq=k), v=0.3, omega=0.1, source="pilot"),
                )
                writer.write(
                    "base/cmd_vel",
                    Twist(header=Header(stamp=t, seq=k), v=0.3, omega=0.1, source="safety"),
                )
                if k == 3:
                    event = TrialEvent(header=Header(stamp=t), kind="swap", message="gbr")
                    writer.write("trial/event", event)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("render") / "trial.mcap"
    write_recording(path, episodes=2)
    return path


BANDS = HEADER_PX + LEGEND_PX  # the text panel above the room, the legend below


@pytest.mark.parametrize("suffix", [".mp4", ".webm"])
def test_video_is_vp9_with_one_frame_per_truth_message(
    recording: Path, tmp_path: Path, suffix: str
) -> None:
    """VP8 / VP9 (which browsers play), not MPEG-4 Part 2 ('mp4v', which none does)."""
    out = tmp_path / f"trial{suffix}"
    summary = render(recording, out, RenderOptions(size=300))
    assert summary.frames == 2 * FRAMES
    assert summary.episodes == [0, 1]
    capture = cv2.VideoCapture(str(out))
    try:
        assert capture.isOpened()
        fourcc = int(capture.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode()
        assert fourcc.upper() in ({".webm": "VP80", ".mp4": "VP90"}[suffix], "VP09"), fourcc
        frames = 0
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            if frames == 0:
                assert frame.shape == (300 + BANDS, 300, 3)
                assert frame.std() > 10  # a picture, not a blank
            frames += 1
        assert frames == 2 * FRAMES
    finally:
        capture.release()


def test_gif_of_one_episode(recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "trial.gif"
    summary = render(recording, out, RenderOptions(episode=1, size=200, fps=5))
    assert summary.frames == FRAMES
    assert summary.start == pytest.approx(FRAMES * DT)
    with Image.open(out) as gif:
        assert gif.n_frames == FRAMES
        assert gif.info["duration"] == 200
        first = np.asarray(gif.convert("RGB"))
        assert first.shape == (200 + BANDS, 200, 3) and first.std() > 10


def test_png_dump_shows_the_robot_where_it_is(recording: Path, tmp_path: Path) -> None:
    frames = tmp_path / "frames"
    summary = render(
        recording, tmp_path / "t.mp4", RenderOptions(episode=0, size=400, frames_dir=frames)
    )
    pngs = sorted(frames.glob("*.png"))
    assert len(pngs) == FRAMES
    view = summary.view
    for k in (0, FRAMES - 1):
        image = cv2.imread(str(pngs[k]))
        x, y, theta = robot_pose(k)
        # Half a radius behind the centre: clear of the heading line and command arcs.
        back = view.px(
            x - 0.5 * ROBOT_RADIUS * math.cos(theta), y - 0.5 * ROBOT_RADIUS * math.sin(theta)
        )
        assert tuple(int(c) for c in image[back[1], back[0]]) == ROBOT_COLOUR
        # And a point well away from the robot is not its colour.
        far = view.px(x, y + 1.0)
        assert tuple(int(c) for c in image[far[1], far[0]]) != ROBOT_COLOUR


def test_detections_are_drawn_in_the_world(recording: Path, tmp_path: Path) -> None:
    """The laser cross of person 2 lands on person 2's truth position, frame after frame."""
    frames = tmp_path / "frames"
    summary = render(
        recording, tmp_path / "t.gif", RenderOptions(episode=0, size=400, frames_dir=frames)
    )
    view = summary.view
    u, v = view.px(6.5, 2.5)
    for png in sorted(frames.glob("*.png"))[::4]:
        patch = cv2.imread(str(png))[v - 2 : v + 3, u - 2 : u + 3].reshape(-1, 3)
        # The cross is dark red over the member's orange disc.
        assert any(int(b) < 60 and int(g) < 60 and int(r) > 80 for b, g, r in patch)


def test_missing_topics_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "truth_only.mcap"
    with McapWriter(path) as writer:
        for k in range(3):
            writer.write(
                "sim/truth",
                SimTruth(header=Header(stamp=k * DT), task="follow", robot=Pose(x=1.0, y=1.0)),
            )
    assert render(path, tmp_path / "a.mp4").frames == 3
    with pytest.raises(ValueError, match="episode 4"):
        render(path, tmp_path / "b.mp4", RenderOptions(episode=4))
    with pytest.raises(ValueError, match=r"\.mp4, \.webm or \.gif"):
        render(path, tmp_path / "c.avi")
    empty = tmp_path / "empty.mcap"
    with McapWriter(empty) as writer:
        writer.write("base/cmd_vel", Twist(header=Header(), v=0.0, omega=0.0, source="safety"))
    with pytest.raises(ValueError, match="no sim/truth"):
        render(empty, tmp_path / "d.mp4")


def test_cli_render(recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from telesocial.cli import main

    out = tmp_path / "cli.gif"
    assert (
        main(["render", str(recording), "--out", str(out), "--episode", "0", "--size", "160"]) == 0
    )
    captured = capsys.readouterr()
    assert out.stat().st_size > 1000
    assert f"render: {FRAMES} frames" in captured.out
    assert f"{FRAMES}/{FRAMES} frames" in captured.err
    assert main(["render", str(recording), "--out", str(out), "--episode", "9"]) == 1
    assert "no episode 9" in capsys.readouterr().err


def test_the_camera_wedge_stops_at_the_walls_and_text_stays_off_the_room(tmp_path: Path) -> None:
    """The robot 0.6 m from the west wall, facing it: beyond the wall, no wedge; and the
    text panel and the legend are bands of their own, not drawn over the room."""
    from evaluation.render import FOV, OUTSIDE

    path = tmp_path / "wall.mcap"
    with McapWriter(path) as writer:
        truth = SimTruth(
            header=Header(stamp=0.0, frame="world"),
            task="group",
            robot=Pose(x=0.6, y=5.0, theta=math.pi),
            people=[PersonTruth(id=1, x=3.0, y=5.0, role="target")],
            target_id=1,
        )
        writer.write("sim/truth", truth)
    frames = tmp_path / "frames"
    frames.mkdir()
    render(path, tmp_path / "w.gif", RenderOptions(size=400, frames_dir=frames))
    image = cv2.imread(str(frames / "frame_000000.png"))
    assert image.shape == (400 + BANDS, 400, 3)
    # Left of the west wall (x < 0, the margin band): the plain outside colour only.
    outside = image[HEADER_PX + 40 : HEADER_PX + 360, 0:8].reshape(-1, 3)
    assert (outside == np.array(OUTSIDE)).all(axis=1).mean() > 0.99
    # Inside the room, in front of the robot: the blended wedge is there.
    u, v = 14 + 10, HEADER_PX + 200  # just inside the wall, level with the robot
    assert not (image[v, u] == np.array(OUTSIDE)).all()
    # No wedge colour in the text band above the room.
    band = image[:HEADER_PX].reshape(-1, 3)
    assert not (np.abs(band.astype(int) - np.array(FOV)).sum(axis=1) < 30).any()
