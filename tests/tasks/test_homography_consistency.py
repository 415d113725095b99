"""Camera-centre consistency check (tasks/homography/consistency.py)."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.homography.consistency import CentreCheckConfig, camera_centres, centre_deviation
from tasks.homography.geometry import compose
from tasks.homography.types import CameraPose

WH = (1280, 720)


def _pose(x: float = -1.5, y: float = -21.0, z: float = 8.5, pan: float = 0.0, focal: float = 1400.0) -> CameraPose:
    return CameraPose(x_m=x, y_m=y, z_m=z, pan_rad=pan, tilt_rad=0.35, roll_rad=0.0, focal_px=focal)


def _series(n: int = 60) -> np.ndarray:
    """A panning, zooming camera about one centre: n image→rink homographies."""
    return np.stack([compose(_pose(pan=-0.6 + 1.2 * i / n, focal=1200.0 + 40.0 * i), WH) for i in range(n)])


def test_centres_recover_the_camera_of_each_homography() -> None:
    H = _series(20)
    C = camera_centres(H, WH)
    assert np.allclose(C, [-1.5, -21.0, 8.5], atol=1e-6)


def test_missing_and_singular_homographies_have_no_centre() -> None:
    H = _series(4)
    H[1] = np.nan
    H[2] = 0.0
    C = camera_centres(H, WH)
    assert np.isfinite(C[[0, 3]]).all()
    assert np.isnan(C[[1, 2]]).all()


def test_a_fit_from_another_camera_position_stands_out() -> None:
    H = _series(60)
    H[30] = compose(_pose(x=11.9, y=-44.8, z=21.9, pan=0.1), WH)  # the wrong fit of clip s1202
    C = camera_centres(H, WH)
    dev = centre_deviation(C, np.ones(60, bool))
    assert dev[30] > 20.0
    assert np.nanmax(np.delete(dev, 30)) < 1e-6


def test_propagated_frames_are_checked_but_do_not_vote() -> None:
    H = _series(40)
    wrong = compose(_pose(x=10.0, y=-50.0, z=16.0), WH)
    H[20:35] = wrong  # a wrong measured fit at 20, carried to 34
    measured = np.zeros(40, bool)
    measured[::2] = True
    measured[21:35] = False
    C = camera_centres(H, WH)
    dev = centre_deviation(C, measured)
    assert (dev[20:35] > 25.0).all()
    assert (dev[:20] < 1e-6).all() and (dev[35:] < 1e-6).all()


def test_a_camera_cut_recentres_after_half_a_window() -> None:
    H = _series(200)
    H[100:] = np.stack([compose(_pose(x=30.0, y=-20.0, z=6.0, pan=-0.5 + 0.01 * i), WH) for i in range(100)])
    C = camera_centres(H, WH)
    dev = centre_deviation(C, np.ones(200, bool), CentreCheckConfig(window_frames=20))
    assert (dev[:75] < 1e-6).all() and (dev[125:] < 1e-6).all()


def test_too_few_reference_frames_give_unknown() -> None:
    H = _series(30)
    C = camera_centres(H, WH)
    ref = np.zeros(30, bool)
    ref[[0, 1, 2]] = True
    assert np.isnan(centre_deviation(C, ref, CentreCheckConfig(min_reference=5))).all()
    assert np.isfinite(centre_deviation(C, ref, CentreCheckConfig(min_reference=3))).all()


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ValueError, match="window_frames"):
        CentreCheckConfig(window_frames=0)
    with pytest.raises(ValueError, match="min_reference"):
        CentreCheckConfig(min_reference=0)
    with pytest.raises(ValueError, match="reference flags"):
        centre_deviation(np.zeros((3, 3)), np.ones(4, bool))


def test_frames_table_carries_the_centre_and_the_warehouse_lists_suspect_frames(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import re
    from pathlib import Path

    from flows.stages import frames_table
    from tasks.homography.consistency import SUSPECT_DEV_M
    from tasks.homography.types import HomographySeries
    from tasks.io.parquet import prepare_table, write_partition
    from tasks.warehouse import SQL_DIR, refresh_warehouse, run_query

    H = _series(30)
    H[12] = compose(_pose(x=12.0, y=-45.0, z=22.0), WH)  # one wrong measured fit
    H[20] = np.nan
    status = np.array(["measured"] * 30, dtype="<U12")
    status[20] = "missing"
    series = HomographySeries(H=H, status=status, n_landmarks=np.full(30, 6), n_inliers=np.full(30, 5),
                              reproj_rmse_m=np.full(30, 0.05), sigma_m=np.full(30, 0.1))
    df = frames_table(series, np.arange(30), WH)
    assert np.allclose(df.loc[0, ["camera_x_m", "camera_y_m", "camera_z_m"]].to_numpy(float), [-1.5, -21.0, 8.5])
    assert df["camera_dev_m"].isna().tolist() == [i == 20 for i in range(30)]
    assert df.loc[12, "camera_dev_m"] > 20.0
    root = tmp_path / "parquet"
    write_partition(root, "frames", prepare_table("frames", df, game_id="g1", season="s", fps=30.0))
    refresh_warehouse(tmp_path)
    got = run_query(tmp_path, "select frame, status from suspect_frames order by frame").to_pylist()
    assert got == [{"frame": 12, "status": "measured"}]
    sql = (Path(SQL_DIR) / "suspect_frames.sql").read_text()
    assert float(re.findall(r"camera_dev_m > ([0-9.]+)", sql)[-1]) == SUSPECT_DEV_M


def test_stabilize_drops_a_measurement_from_another_camera_only_when_asked() -> None:
    from tasks.homography.stabilize import StabilizeConfig, stabilize
    from tasks.homography.types import FrameHomography, LocalisationError

    H = _series(40)
    wrong = compose(_pose(x=12.0, y=-45.0, z=22.0, pan=0.0), WH)
    meas = [FrameHomography(H=(wrong if i == 25 else H[i]), n_landmarks=6, n_inliers=6, reproj_rmse_m=0.02) for i in range(40)]
    inter = [None] * 40  # no registration: each frame stands on its own measurement
    off = stabilize(meas, inter, image_wh=WH)
    on = stabilize(meas, inter, image_wh=WH, config=StabilizeConfig(centre_max_dev_m=3.0))
    keep = np.arange(40) != 25
    assert np.allclose(on.H[keep], off.H[keep], equal_nan=True)
    assert off.status[25] == "measured" and on.status[25] != "measured"
    with pytest.raises(LocalisationError, match="centre_max_dev_m"):
        StabilizeConfig(centre_max_dev_m=0.0)
