"""The rink template against the published (NHL) dimensions and its symmetries."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tasks import rink as rk

FT = rk.FT


def test_nhl_defaults_match_published_dimensions() -> None:
    r = rk.NHL
    assert r.length_m == pytest.approx(60.96, abs=1e-3)
    assert r.width_m == pytest.approx(25.91, abs=1e-2)
    assert r.corner_radius_m == pytest.approx(8.53, abs=1e-2)
    assert r.half_length_m - r.goal_line_x_m == pytest.approx(3.35, abs=1e-2)
    # blue line zone edge 75 ft from the end boards
    assert r.half_length_m - (r.blue_line_x_m + r.blue_line_width_m / 2) == pytest.approx(75 * FT)
    assert r.end_spot_x_m == pytest.approx(r.goal_line_x_m - 20 * FT)
    assert r.spot_offset_y_m == pytest.approx(6.71, abs=1e-2)
    # neutral spots 5 ft from the blue line's neutral-zone edge
    assert (r.blue_line_x_m - r.blue_line_width_m / 2) - r.neutral_spot_x_m == pytest.approx(5 * FT)


def test_catalogue_holds_the_25_design_landmarks_and_zoom_extras() -> None:
    table = rk.landmark_table()
    groups = {}
    for lm in table.values():
        groups.setdefault(lm.group, []).append(lm)
    expected = {
        "red_board": 2,
        "blue_board": 4,
        "goal_board": 4,
        "goalpost": 4,
        "centre_circle_line": 2,
        "centre_dot": 1,
    }
    for g, n in expected.items():
        assert len(groups[g]) == n, g
    assert len(groups["faceoff_spot"]) == 8  # 4 end-zone + 4 neutral
    assert len(groups["circle_point"]) >= 16
    assert len(groups["crease_point"]) >= 4
    assert len(table) == len(rk.landmarks())  # names are unique
    assert set(g for g in groups) <= set(rk.LANDMARK_GROUPS)


@pytest.mark.parametrize("name,x,y", [
    ("red_board_near", 0.0, -85 / 2 * FT),
    ("centre_dot", 0.0, 0.0),
    ("goalpost_right_far", 89 * FT, 3 * FT),
    ("faceoff_end_left_near", -69 * FT, -22 * FT),
    ("centre_circle_far", 0.0, 15 * FT),
])
def test_named_positions(name: str, x: float, y: float) -> None:
    lm = rk.landmark_table()[name]
    assert (lm.x_m, lm.y_m) == pytest.approx((x, y), abs=1e-6)


def test_goal_line_meets_the_curved_boards() -> None:
    lm = rk.landmark_table()["goal_board_right_far"]
    assert rk.NHL.distance_to_boards([[lm.x_m, lm.y_m]])[0] == pytest.approx(0.0, abs=1e-9)
    assert lm.y_m < rk.NHL.half_width_m  # inside the corner, not on the straight boards


@pytest.mark.parametrize("rink", [rk.NHL, rk.INTERNATIONAL])
def test_landmarks_are_symmetric_about_both_axes(rink: rk.RinkTemplate) -> None:
    _names, xy = rk.landmark_xy(rink)
    pts = {tuple(np.round(p, 9)) for p in xy}
    for p in xy:
        assert tuple(np.round([-p[0], p[1]], 9)) in pts
        assert tuple(np.round([p[0], -p[1]], 9)) in pts
    assert rink.contains(xy, margin_m=-1e-9).all()


def test_markings_lie_on_the_ice() -> None:
    for m in rk.markings():
        d = rk.NHL.distance_to_boards(m.points_m)
        assert (d >= -1e-6).all(), m.name


def test_boards_normal_points_outwards() -> None:
    n = rk.NHL.boards_normal([[0.0, -10.0], [29.0, 0.0], [28.0, 11.0]])
    assert n[0] == pytest.approx([0, -1])
    assert n[1] == pytest.approx([1, 0])
    assert np.linalg.norm(n[2]) == pytest.approx(1.0)
    assert n[2][0] > 0 and n[2][1] > 0


def test_international_preset_and_custom_file(tmp_path) -> None:
    assert rk.load_rink("international").length_m == 60.0
    f = tmp_path / "community.json"
    f.write_text(json.dumps({"length_m": 56.0, "width_m": 24.0, "corner_radius_m": 7.0}))
    r = rk.load_rink(f)
    assert r.name == "community" and r.length_m == 56.0
    assert r.goal_line_from_end_m == rk.NHL.goal_line_from_end_m


@pytest.mark.parametrize("data,msg", [
    ({"length_m": -1}, "length_m must be a positive number"),
    ({"widht_m": 20}, "unknown field"),
    ({"width_m": 70}, "must be smaller than length_m"),
])
def test_bad_rink_configs_are_rejected_with_the_field_named(tmp_path, data, msg) -> None:
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(data))
    with pytest.raises(rk.RinkConfigError, match=msg):
        rk.load_rink(f)


def test_unknown_preset_lists_valid_ones() -> None:
    with pytest.raises(rk.RinkConfigError, match="international"):
        rk.load_rink("olympic-size")
