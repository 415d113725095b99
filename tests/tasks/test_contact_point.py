"""The detector's ground-contact point (``Detections.contact_uv``) carried through post-processing,
the flows' chunk arrays, tracking (tracks' foot_u_px / foot_v_px / foot_source) and the velocity
stage's ``foot_point='contact'``."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from flows.stages import detections_from_chunks
from tasks.detection.postprocess import postprocess
from tasks.detection.types import DetectionError, Detections
from tasks.synth.camera import Camera, apply_homography
from tasks.tracking import track_game
from tasks.velocity import estimate_velocities

FPS = 30.0


def _dets(xyxy: list[list[float]], contact: list[list[float]] | None) -> Detections:
    n = len(xyxy)
    return Detections(np.asarray(xyxy, np.float32), np.full(n, 0.9, np.float32), np.zeros(n, np.int32),
                      contact_uv=None if contact is None else np.asarray(contact, np.float32))


def test_contact_points_follow_their_boxes_through_indexing_and_nms() -> None:
    d = _dets([[0, 0, 10, 40], [1, 0, 11, 40], [100, 0, 110, 40]], [[5, 38], [6, 37], [104, 39]])
    assert np.allclose(d.foot_uv, [[5, 38], [6, 37], [104, 39]])
    kept = postprocess(d)  # the second box overlaps the first (same class) and goes
    assert len(kept) == 2
    assert kept.contact_uv is not None
    assert np.allclose(kept.contact_uv, [[5, 38], [104, 39]])
    assert np.allclose(d[[2]].contact_uv, [[104, 39]])
    # without a contact point the foot point is the bottom-centre
    assert np.allclose(_dets([[0, 0, 10, 40]], None).foot_uv, [[5, 40]])


@pytest.mark.parametrize(("contact", "message"), [
    ([[1, 2]], "contact_uv has 1 rows for 2 boxes"),
    ([[1, 2], [np.nan, 3]], "must be finite"),
])
def test_malformed_contact_points_are_refused(contact: list[list[float]], message: str) -> None:
    with pytest.raises(DetectionError, match=message):
        _dets([[0, 0, 10, 40], [20, 0, 30, 40]], contact)


def test_chunk_arrays_round_trip_contact_points_and_old_chunks_have_none() -> None:
    arrays = {
        "frame": np.array([0, 1]), "det_frame": np.array([0, 0, 1]),
        "det_xyxy": np.array([[0, 0, 10, 40], [20, 0, 30, 40], [0, 0, 10, 40]], np.float32),
        "det_score": np.full(3, 0.9, np.float32), "det_class_id": np.zeros(3, np.int32),
        "class_names": np.array(["player_light", "player_dark", "goalie_light", "goalie_dark", "referee"]),
        "feat": np.zeros((0, 0), np.float32),
        "det_contact_uv": np.array([[5, 38], [25, 39], [np.nan, np.nan]], np.float32),
    }
    dets, _ = detections_from_chunks(arrays)
    assert dets[0].contact_uv is not None and np.allclose(dets[0].contact_uv, [[5, 38], [25, 39]])
    assert dets[1].contact_uv is None  # NaN rows: the detector gave none
    old = {k: v for k, v in arrays.items() if k != "det_contact_uv"}
    assert all(d.contact_uv is None for d in detections_from_chunks(old)[0])


def _walker(n: int, offset: tuple[float, float] | None, drop: frozenset[int] = frozenset()) -> list[Detections]:
    out = []
    for f in range(n):
        if f in drop:
            out.append(Detections.empty())
            continue
        x = 100.0 + 4.0 * f
        box = [[x, 200.0, x + 30.0, 290.0]]
        contact = None if offset is None else [[x + 15.0 + offset[0], 290.0 + offset[1]]]
        out.append(_dets(box, contact))
    return out


def test_tracks_take_the_detector_contact_point_and_interpolate_its_offset_across_gaps() -> None:
    df = track_game(_walker(40, (3.0, -6.0), drop=frozenset({20, 21})), None, None, FPS, stitch=False, split=False)
    assert df["track_id"].nunique() == 1
    measured = df[~df["interpolated"]]
    assert (measured["foot_source"] == "detector").all()
    assert np.allclose(measured["foot_u_px"], (measured["x1"] + measured["x2"]) / 2 + 3.0, atol=1e-4)
    assert np.allclose(measured["foot_v_px"], measured["y2"] - 6.0, atol=1e-4)
    filled = df[df["interpolated"]]
    assert sorted(filled["frame"]) == [20, 21]
    assert np.allclose(filled["foot_v_px"], filled["y2"] - 6.0, atol=1e-4)
    assert df.attrs["counters"]["rows_detector_contact"] == len(df)
    plain = track_game(_walker(40, None), None, None, FPS, stitch=False, split=False)
    assert (plain["foot_source"] == "box").all()
    assert np.allclose(plain["foot_v_px"], plain["y2"])


def _cam() -> Camera:
    return Camera(x_m=0.0, y_m=-22.0, z_m=10.0, pan_rad=0.0, tilt_rad=0.45, focal_px=1000.0,
                  width_px=1280, height_px=720)


def test_velocity_contact_foot_point_uses_detector_rows_and_centre_height_elsewhere() -> None:
    """Boxes whose bottom bobs ±12 px (a stride) around the true contact point: the detector's
    contact point gives the true 5 m/s; the box-based default does not; rows marked 'box' fall
    back to centre_height exactly."""
    cam = _cam()
    n = 90
    t = np.arange(n) / FPS
    xy = np.stack([-8 + 5.0 * t, np.zeros(n)], axis=1)
    uv = apply_homography(cam.rink_to_image(), xy)
    bob = 12.0 * np.sin(2 * np.pi * 1.5 * t)
    tracks = pd.DataFrame({
        "frame": np.arange(n), "track_id": 0, "player_id": 0, "team": "light", "role": "player",
        "x1": uv[:, 0] - 15, "y1": uv[:, 1] - 90 + bob, "x2": uv[:, 0] + 15, "y2": uv[:, 1] + bob,
        "score": 0.9, "foot_u_px": uv[:, 0], "foot_v_px": uv[:, 1], "foot_source": "detector",
        "x_m": xy[:, 0], "y_m": xy[:, 1],
    })
    H = np.broadcast_to(cam.image_to_rink(), (n, 3, 3)).copy()
    contact = estimate_velocities(tracks, FPS, "savgol", H=H, foot_point="contact")
    box = estimate_velocities(tracks, FPS, "savgol", H=H, foot_point="centre_height")
    inner = slice(15, n - 15)
    err_contact = np.abs(contact["speed_mps"].to_numpy()[inner] - 5.0).max()
    err_box = np.abs(box["speed_mps"].to_numpy()[inner] - 5.0).max()
    assert err_contact < 0.02 < 0.1 < err_box
    as_box = estimate_velocities(tracks.assign(foot_source="box"), FPS, "savgol", H=H, foot_point="contact")
    assert np.allclose(as_box["speed_mps"], box["speed_mps"], equal_nan=True)
