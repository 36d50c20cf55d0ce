"""The recorder's Foxglove scene channel: `viz/scene` beside the JSON channels it is drawn
from, with the well-known protobuf schema, and passed over by telesocial's readers."""

from __future__ import annotations

from pathlib import Path

from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader

from schemas.codec import encode
from schemas.mcap_io import read_messages
from schemas.messages import Detection, Detections, Header, Track, Tracks
from services.recorder.recording import RecorderConfig, Recording
from telesocial.endpoints import RawSample


def tracks(stamp: float) -> Tracks:
    track = Track(
        id=4,
        rho=2.0,
        phi=0.0,
        rho_dot=0.0,
        phi_dot=0.0,
        x=2.0,
        y=0.0,
        vx=0.0,
        vy=0.0,
        confidence=0.9,
        age=1.0,
        is_target=True,
    )
    return Tracks(header=Header(stamp=stamp), tracks=[track], target_id=4)


def test_a_recording_has_a_scene_channel_that_readers_pass_over(tmp_path: Path) -> None:
    rec = Recording("s", RecorderConfig(directory=tmp_path))
    for i in range(5):
        t = 1000.0 + i / 10
        laser = Detections(header=Header(stamp=t), sensor="laser", detections=[Detection(x=2, y=0)])
        rec.write(RawSample("robot/sensors/laser", encode(laser), "", t))
        rec.write(RawSample("robot/perception/tracks", encode(tracks(t)), "", t + 0.01))
    rec.write(RawSample("robot/perception/tracks", b"{broken", "", 1001.0))
    rec.close()
    path = tmp_path / "s-000.mcap"
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        scene = channels["robot/viz/scene"]
        schema = summary.schemas[scene.schema_id]
        assert (scene.message_encoding, schema.name, schema.encoding) == (
            "protobuf",
            "foxglove.SceneUpdate",
            "protobuf",
        )
        scenes = [
            SceneUpdate.FromString(m.data) for _, _, m in reader.iter_messages(["robot/viz/scene"])
        ]
    assert len(scenes) == 5  # one per good tracks message; the broken one is not drawn
    entities = {e.id: e for e in scenes[-1].entities}
    assert entities["tracks"].texts[0].text == "4 target"
    assert len(entities["detections/laser"].spheres) == 1
    assert rec.counts == {"sensors/laser": 5, "perception/tracks": 6}  # the scene is not counted
    stream = read_messages(path)
    topics = [m.topic for m in stream]
    assert "viz/scene" not in topics and len(topics) == 10
    assert dict(stream.rejected_by_topic) == {"perception/tracks": 1}  # only the bad record
