"""MCAP trace: written frame by frame in video time, read back with the mcap reader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader

from schemas import SCHEMA_VERSION, VERSION_KEY
from schemas.messages import IMPACT_SCHEMA, JSON_SCHEMAS, TOPIC_IMPACTS
from tasks.errors import InvalidArgumentError, SchemaError
from tasks.io.mcap import GameTraceWriter, TraceInfo, read_trace, time_ns, write_game_trace
from tasks.rink import INTERNATIONAL, markings

FPS = 25.0
N_FRAMES = 6


def game_tables() -> dict[str, pd.DataFrame]:
    f = np.arange(N_FRAMES)
    frames = pd.DataFrame(
        {
            "frame": f,
            "t_s": f / FPS,
            "status": "measured",
            "n_landmarks": 6,
            "n_inliers": 5,
            "reproj_rmse_m": 0.1,
        }
    )
    for i in range(3):
        for j in range(3):
            frames[f"h{i}{j}"] = float(i == j) + 0.01 * i
    frames.loc[3, "h00"] = np.nan  # missing homography
    frames.loc[3, "status"] = "missing"
    tracks = pd.DataFrame(
        {
            "frame": np.repeat(f, 2),
            "track_id": np.tile([1, 2], N_FRAMES),
            "player_id": np.tile([7.0, np.nan], N_FRAMES),
            "team": np.tile(["light", "dark"], N_FRAMES),
            "x1": 100.0,
            "y1": 50.0,
            "x2": 130.0,
            "y2": 140.0,
            "x_m": np.tile([0.0, 5.0], N_FRAMES) + np.repeat(f * 0.2, 2),
            "y_m": np.tile([1.0, -2.0], N_FRAMES),
        }
    )
    tracks.loc[(tracks.frame == 4) & (tracks.track_id == 2), "x_m"] = np.nan  # no position
    velocities = tracks[["frame", "track_id", "player_id", "team", "x_m", "y_m"]].assign(
        vx_mps=5.0,
        vy_mps=np.tile([0.0, 1.0], N_FRAMES),
        speed_mps=np.tile([5.0, np.hypot(5, 1)], N_FRAMES),
        band="medium",
    )
    detections = tracks[["frame", "x1", "y1", "x2", "y2", "team"]].assign(
        score=0.9, class_name="player_light"
    )
    impacts = pd.DataFrame(
        {
            "impact_id": [1, 2],
            "frame": [2, 5],
            "t_s": [2 / FPS, 5 / FPS],
            "source": ["candidate", "upstream"],
            "kind": ["player-player", "player-boards"],
            "track_a": [1, 2],
            "track_b": [2, None],
            "closing_velocity_mps": [4.5, 6.25],
            "band": ["medium", "high"],
            "contact_type": [None, "shoulder"],
        }
    )
    return {
        "frames": frames,
        "tracks": tracks,
        "velocities": velocities,
        "detections": detections,
        "impacts": impacts,
    }


@pytest.fixture(scope="module")
def trace_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "2025-26" / "g1.mcap"
    images = ((i, np.full((18, 32, 3), 10 * i, np.uint8)) for i in range(N_FRAMES))
    info = TraceInfo("g1", "2025-26", FPS, INTERNATIONAL, {"pipeline_version": "0.1.0"})
    t = game_tables()
    write_game_trace(path, info, images=images, camera_every=2, **t)
    return path


def test_every_channel_has_the_expected_number_of_messages(trace_path: Path) -> None:
    counts = read_trace(trace_path).counts()
    assert counts == {
        "/rink": 1,
        "/homography": N_FRAMES,
        "/detections": N_FRAMES,
        "/tracks": N_FRAMES,
        "/velocity": N_FRAMES,
        "/impacts": 2,
        "/camera/compressed": 3,  # frames 0, 2, 4
    }


def test_log_times_are_video_time_in_integer_nanoseconds_in_order(trace_path: Path) -> None:
    trace = read_trace(trace_path)
    times = [m.log_time_ns for m in trace.topic("/tracks")]
    assert times == [round(k / FPS * 1e9) for k in range(N_FRAMES)]
    assert all(isinstance(t, int) for t in times)
    everything = [m.log_time_ns for m in trace.messages]
    assert everything == sorted(everything)
    assert [m.log_time_ns for m in trace.topic(TOPIC_IMPACTS)] == [80_000_000, 200_000_000]
    assert [m.log_time_ns for m in trace.topic("/camera/compressed")] == [
        0,
        80_000_000,
        160_000_000,
    ]


def test_metadata_carries_the_schema_version_and_the_game(trace_path: Path) -> None:
    meta = read_trace(trace_path).metadata
    assert meta[VERSION_KEY] == SCHEMA_VERSION
    assert (meta["game_id"], meta["season"], float(meta["fps"])) == ("g1", "2025-26", FPS)
    assert json.loads(meta["rink_template_json"])["length_m"] == 60.0
    assert meta["pipeline_version"] == "0.1.0"


def test_rink_scene_holds_one_line_per_template_marking(trace_path: Path) -> None:
    (rink,) = read_trace(trace_path).topic("/rink")
    assert rink.schema_name == "foxglove.SceneUpdate"
    lines = rink.message.entities[0].lines
    expected = markings(INTERNATIONAL)
    assert len(lines) == len(expected)
    assert len(lines[0].points) == len(expected[0].points_m)
    assert lines[0].points[0].x == pytest.approx(expected[0].points_m[0][0])


def test_homography_messages_carry_the_nine_floats_or_null_when_missing(trace_path: Path) -> None:
    msgs = [m.message for m in read_trace(trace_path).topic("/homography")]
    assert msgs[0]["h"] == pytest.approx([1, 0, 0, 0.01, 1.01, 0.01, 0.02, 0.02, 1.02])
    assert msgs[3]["h"] is None and msgs[3]["status"] == "missing"
    assert msgs[1]["n_inliers"] == 5 and msgs[1]["reproj_rmse_m"] == pytest.approx(0.1)


def test_detections_are_boxes_in_pixels(trace_path: Path) -> None:
    msg = read_trace(trace_path).topic("/detections")[1].message
    assert len(msg.points) == 2
    box = msg.points[0]
    assert [(p.x, p.y) for p in box.points] == [(100, 50), (130, 50), (130, 140), (100, 140)]
    assert box.timestamp.nanos == 40_000_000


def test_tracks_are_cubes_in_rink_metres_with_id_text_and_velocity_arrow(trace_path: Path) -> None:
    msgs = [m.message for m in read_trace(trace_path).topic("/tracks")]
    ent = {e.id: e for e in msgs[1].entities}
    assert set(ent) == {"track-1", "track-2"}
    assert ent["track-1"].cubes[0].pose.position.x == pytest.approx(0.2)
    assert ent["track-1"].texts[0].text == "#1 p7"
    assert ent["track-2"].texts[0].text == "#2"
    assert ent["track-1"].arrows[0].shaft_length == pytest.approx(5.0 * 0.5)
    assert {e.id for e in msgs[4].entities} == {"track-1"}  # track 2 has no position there


def test_velocity_messages_are_plottable_scalars_per_track(trace_path: Path) -> None:
    msg = read_trace(trace_path).topic("/velocity")[2].message
    by_track = {t["track_id"]: t for t in msg["tracks"]}
    assert by_track[1]["speed_mps"] == 5.0 and by_track[1]["player_id"] == 7
    assert by_track[2]["player_id"] is None
    assert by_track[2]["speed_mps"] == pytest.approx(np.hypot(5, 1))


def test_impact_messages_keep_their_values(trace_path: Path) -> None:
    msgs = [m.message for m in read_trace(trace_path).topic(TOPIC_IMPACTS)]
    assert msgs[0]["closing_velocity_mps"] == 4.5 and msgs[0]["kind"] == "player-player"
    assert msgs[1]["track_b"] is None and msgs[1]["contact_type"] == "shoulder"
    assert set(msgs[0]) == set(IMPACT_SCHEMA["properties"])


def test_json_channels_carry_their_json_schema(trace_path: Path) -> None:
    with open(trace_path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    by_topic = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    for topic, schema in JSON_SCHEMAS.items():
        assert by_topic[topic].encoding == "jsonschema"
        assert json.loads(by_topic[topic].data) == schema


def test_camera_frames_are_jpeg(trace_path: Path) -> None:
    import cv2

    msg = read_trace(trace_path).topic("/camera/compressed")[1].message
    assert msg.format == "jpeg"
    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (18, 32, 3) and abs(int(img.mean()) - 20) <= 2


def test_an_error_while_writing_leaves_no_file_behind(tmp_path: Path) -> None:
    path = tmp_path / "g.mcap"
    with (
        pytest.raises(RuntimeError, match=r"stop"),
        GameTraceWriter(path, TraceInfo("g", "s", FPS)) as w,
    ):
        w.write_rink()
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


def test_messages_going_back_in_time_on_a_channel_are_refused(tmp_path: Path) -> None:
    with (
        pytest.raises(InvalidArgumentError, match=r"log time on /velocity"),
        GameTraceWriter(tmp_path / "g.mcap", TraceInfo("g", "s", FPS)) as w,
    ):
        w.write_velocity(3, [])
        w.write_velocity(2, [])
    assert not (tmp_path / "g.mcap").exists()


def test_a_trace_with_an_unknown_major_version_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "g.mcap"
    info = TraceInfo("g", "s", FPS, extra={VERSION_KEY: "9.1"})
    with GameTraceWriter(path, info) as w:
        w.write_rink()
    with pytest.raises(SchemaError, match=r"unknown major 9"):
        read_trace(path)


def test_video_time_must_be_finite_and_not_negative() -> None:
    assert time_ns(1.5) == 1_500_000_000
    with pytest.raises(InvalidArgumentError):
        time_ns(float("nan"))


def test_prepared_arrow_tables_as_written_to_parquet_make_the_same_trace(tmp_path: Path) -> None:
    from tasks.io.parquet import prepare_table

    t = game_tables()
    kw = {"game_id": "g1", "season": "2025-26", "fps": FPS}
    tables = {
        "frames": prepare_table("frames", t["frames"], **kw),
        "tracks": prepare_table("tracks", t["tracks"], **kw),
        "velocities": prepare_table("velocities", t["velocities"], **kw),
        "impacts": prepare_table("impacts", t["impacts"].assign(impact_id=["a", "b"]), **kw),
    }
    path = write_game_trace(tmp_path / "g1.mcap", TraceInfo("g1", "2025-26", FPS), **tables)
    trace = read_trace(path)
    assert trace.counts()["/tracks"] == N_FRAMES
    ent = {e.id: e for e in trace.topic("/tracks")[1].message.entities}
    assert ent["track-1"].texts[0].text == "#1 p7"
    assert [m.message["impact_id"] for m in trace.topic(TOPIC_IMPACTS)] == ["a", "b"]
