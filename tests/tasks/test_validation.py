"""Validation toolkit: grouped errors, Bland–Altman, bands, Kinovea references, sensitivity, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from rinkflow.cli import main
from tasks.synth.camera import Camera, apply_homography
from tasks.validation import (
    SensitivityClip,
    ValidationInputError,
    band_agreement,
    bland_altman,
    clip_sensitivity,
    error_stats,
    read_kinovea,
    reference_speed,
    summarize,
)


def _pairs() -> pd.DataFrame:
    return pd.DataFrame({
        "trial_id": range(8),
        "camera": ["fixed"] * 4 + ["zoom"] * 4,
        "region": ["A", "A", "B", "B"] * 2,
        "movement": ["lateral", "diagonal_1"] * 4,
        "reference_mps": [5.0, 4.0, 6.0, 5.0, 5.0, 4.0, 6.0, 5.0],
        "estimate_mps": [5.1, 3.8, 6.0, 5.3, 4.5, 4.4, 6.9, 5.0],
    })


def test_error_stats_match_a_hand_computation() -> None:
    st = error_stats([5.0, 4.0, 6.0, 5.0], [5.1, 3.8, 6.0, 5.3])
    ae = np.array([0.1, 0.2, 0.0, 0.3])
    assert st["n"] == 4
    assert st["mae_mps"] == pytest.approx(0.15)
    assert st["sd_mps"] == pytest.approx(np.std(ae, ddof=1))
    assert st["mean_pct_error"] == pytest.approx(np.mean(ae / [5, 4, 6, 5] * 100))
    assert st["sd_pct_error"] == pytest.approx(np.std(ae / [5, 4, 6, 5] * 100, ddof=1))


def test_bland_altman_uses_reference_minus_estimate_and_scipy_tests() -> None:
    rng = np.random.default_rng(0)
    ref = rng.uniform(3, 7, 40)
    est = ref - 0.2 + rng.normal(0, 0.1, 40)
    ba = bland_altman(ref, est)
    d = ref - est
    assert ba["bias_mps"] == pytest.approx(d.mean())
    assert ba["loa_high_mps"] - ba["loa_low_mps"] == pytest.approx(2 * 1.96 * np.std(d, ddof=1))
    assert ba["shapiro_p"] == pytest.approx(stats.shapiro(d).pvalue)
    assert ba["prop_bias_slope"] == pytest.approx(stats.linregress((ref + est) / 2, d).slope)
    # a proportional bias is detected
    ba2 = bland_altman(ref, ref * 1.1)
    assert ba2["prop_bias_slope"] < -0.05 and ba2["prop_bias_p"] < 1e-6


def test_band_agreement_counts_matching_bands_and_the_confusion() -> None:
    res = band_agreement([1.0, 3.0, 5.0, 7.9], [1.5, 4.1, 5.5, 8.5])
    assert res["agreement"] == pytest.approx(0.5)
    assert res["confusion"]["low"]["medium"] == 1 and res["confusion"]["high"]["very_high"] == 1


def test_summary_groups_by_camera_region_and_movement() -> None:
    s = summarize(_pairs())
    assert [r["camera"] for r in s["by_camera"]] == ["fixed", "zoom"]
    fixed = s["by_camera"][0]
    assert fixed["mae_mps"] == pytest.approx(0.15) and fixed["n"] == 4
    assert {(r["camera"], r["region"]) for r in s["by_camera_region"]} == {
        ("fixed", "A"), ("fixed", "B"), ("zoom", "A"), ("zoom", "B")}
    assert all("movement" in r for r in s["by_camera_movement"])
    assert s["bland_altman"][1]["camera"] == "zoom"


def test_bad_pairs_name_the_row_and_column() -> None:
    bad = _pairs()
    bad.loc[3, "reference_mps"] = 0.0
    with pytest.raises(ValidationInputError, match=r"row 3: reference_mps must be a finite number > 0"):
        summarize(bad)
    with pytest.raises(ValidationInputError, match=r"missing column\(s\) \['estimate_mps'\]"):
        summarize(_pairs().drop(columns="estimate_mps"))


def test_kinovea_trajectory_and_speed_exports_give_the_reference(tmp_path: Path) -> None:
    traj = tmp_path / "traj.csv"
    t = np.arange(0, 2000, 40)  # ms
    x = 5.0 * t / 1000 * 100  # cm
    lines = ["Trajectory 1", "Time (ms);X (cm);Y (cm)"]
    lines += [f"{a};{str(round(b, 3)).replace('.', ',')};0" for a, b in zip(t, x, strict=True)]
    traj.write_text("\n".join(lines))
    kin = read_kinovea(traj)
    assert kin["x_m"].iloc[-1] == pytest.approx(5.0 * 1.96, rel=1e-3)
    assert reference_speed(kin, 0.2, 1.2) == pytest.approx(5.0, rel=1e-3)
    assert reference_speed(kin, 0.2, 1.2, mode="path") == pytest.approx(5.0, rel=1e-3)
    sp = tmp_path / "speed.csv"
    sp.write_text("Time (s),Speed (km/h)\n0,18\n0.5,18\n1.0,18\n")
    assert reference_speed(read_kinovea(sp), 0.0, 1.0) == pytest.approx(5.0)
    px = tmp_path / "px.csv"
    px.write_text("Time (ms),X (px),Y (px)\n0,1,1\n40,2,2\n")
    with pytest.raises(ValidationInputError, match="calibrate to m, cm or mm"):
        read_kinovea(px)
    with pytest.raises(ValidationInputError, match="outside the export"):
        reference_speed(kin, 0.0, 5.0)


def _clip(region: str, y_m: float) -> SensitivityClip:
    cam = Camera(x_m=0.0, y_m=-22.0, z_m=10.0, pan_rad=0.0, tilt_rad=0.42, focal_px=1000.0,
                 width_px=1280, height_px=720)
    n, fps = 60, 30.0
    xy = np.stack([-3 + 5.0 * np.arange(n) / fps, np.full(n, y_m)], axis=1)
    uv = apply_homography(cam.rink_to_image(), xy)
    H = np.broadcast_to(cam.image_to_rink(), (n, 3, 3)).copy()
    return SensitivityClip(f"c{region}", "fixed", region, "lateral", fps, H, uv, np.full(n, 5.0))


def test_sensitivity_grows_with_offset_shrinks_with_window_and_is_worse_far_away() -> None:
    near = clip_sensitivity(_clip("C", -6.0), modes=("endpoint",))
    far = clip_sensitivity(_clip("D", 8.0), modes=("endpoint",))
    assert (near["mae_unperturbed_mps"] < 1e-9).all()

    def val(df: pd.DataFrame, off: float, win: int, axis: str = "y") -> float:
        r = df[(df.offset_px == off) & (df.window_frames == win) & (df.axis == axis)]
        return float(r["mean_abs_change_mps"].iloc[0])

    assert val(near, 5, 10) < val(near, 10, 10) < val(near, 15, 10)
    assert val(near, 10, 5, "x") == pytest.approx(2 * val(near, 10, 10, "x"), rel=0.05)
    assert val(far, 10, 10) > 2 * val(near, 10, 10)
    const = clip_sensitivity(_clip("C", -6.0), modes=("constant",))
    # a constant offset only acts through perspective: far smaller than a mislocated endpoint
    along = (const.axis == "x").to_numpy()  # the offset along the motion (lateral = image x)
    assert (const["mean_abs_change_mps"].to_numpy()[along]
            < 0.2 * near["mean_abs_change_mps"].to_numpy()[along]).all()


def test_cli_validate_writes_summary_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pairs = tmp_path / "pairs.csv"
    _pairs().to_csv(pairs, index=False)
    out = tmp_path / "out"
    assert main(["validate", str(pairs), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) >= {"by_camera", "by_camera_region", "by_camera_movement", "bland_altman"}
    assert (out / "bland_altman_fixed.png").stat().st_size > 1000
    assert "fixed: n=4 MAE=0.150 m/s" in capsys.readouterr().out
    assert main(["validate", str(tmp_path / "missing.csv"), "--out", str(out)]) == 2


def test_cli_validate_takes_kinovea_exports_as_the_reference(tmp_path: Path) -> None:
    (tmp_path / "k1.csv").write_text("Time (ms),X (m),Y (m)\n0,0,0\n500,2.5,0\n1000,5.0,0\n")
    pairs = pd.DataFrame({"camera": ["fixed", "fixed"], "region": ["A", "B"], "movement": ["lateral"] * 2,
                          "reference_file": ["k1.csv", ""], "t_start_s": [0.0, None], "t_end_s": [1.0, None],
                          "reference_mps": [None, 4.0], "estimate_mps": [5.2, 4.1]})
    pairs.to_csv(tmp_path / "pairs.csv", index=False)
    assert main(["validate", str(tmp_path / "pairs.csv"), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    resolved = pd.read_csv(tmp_path / "o" / "pairs_resolved.csv")
    assert resolved.reference_mps.tolist() == pytest.approx([5.0, 4.0])


@pytest.mark.slow
def test_cli_sensitivity_runs_on_a_rendered_study3_clip(tmp_path: Path) -> None:
    from tasks.synth.clip import write_clip
    from tasks.synth.config import ClipConfig

    cfg = ClipConfig(scenario="study3", camera="fixed", region="C", movement="lateral", seed=3,
                     n_frames=40, width=320, height=180)
    write_clip(cfg, tmp_path / "clips", video=False)
    out = tmp_path / "sens"
    assert main(["sensitivity", str(tmp_path / "clips"), "--out", str(out), "--windows", "5,10",
                 "--quiet"]) == 0
    table = pd.read_csv(out / "sensitivity.csv")
    assert set(table.window_frames) == {5, 10} and set(table.region) == {"C"}
    assert (out / "sensitivity_endpoint.png").exists()
    assert main(["sensitivity", str(tmp_path / "nothing"), "--out", str(out)]) == 2
