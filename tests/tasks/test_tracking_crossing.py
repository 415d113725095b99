"""Crossing resolver (tasks.tracking.crossing): constructed two-player encounters."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.errors import InvalidArgumentError
from tasks.tracking.crossing import CrossingConfig, resolve_crossings
from tasks.tracking.errors import TrackingInputError

FPS = 30.0
CONTACT = CrossingConfig(rule="contact", close_m=1.0)


def _table(p1: np.ndarray, p2: np.ndarray, swap_at: int | None, labels: tuple[str, str] = ("light", "light"),
           noise: float = 0.03, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rows of two players (positions (F, 2) each) as tracks 1 and 2; after ``swap_at`` the
    tracks hold each other's player. Returns track ids, frames, xy, labels, true player (1/2)."""
    rng = np.random.default_rng(seed)
    F = len(p1)
    fr = np.concatenate([np.arange(F), np.arange(F)])
    player = np.concatenate([np.full(F, 1), np.full(F, 2)])
    tid = player.copy()
    if swap_at is not None:
        tid[(fr > swap_at)] = 3 - player[fr > swap_at]
    xy = np.concatenate([p1, p2]) + rng.normal(0, noise, (2 * F, 2))
    lab = np.where(player == 1, labels[0], labels[1])
    return tid, fr, xy, lab, player


def _crossing(F: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Two players passing through one spot (an X) at frame F/2, keeping their velocities."""
    t = np.arange(F) / FPS
    tc = t[F // 2]
    p1 = np.stack([5.0 * (t - tc), 2.0 * (t - tc)], axis=1)
    p2 = np.stack([-5.0 * (t - tc), 2.0 * (t - tc)], axis=1)
    return p1, p2


def _collision(F: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Head-on collision at frame F/2: both skate at each other at 4 m/s, meet 0.5 m apart and
    bounce back (1 m/s and 1.5 m/s, one veering off in y)."""
    t = np.arange(F) / FPS - (F // 2) / FPS
    before = t <= 0
    p1 = np.where(before[:, None], np.stack([-0.25 + 4.0 * t, 0 * t], axis=1),
                  np.stack([-0.25 - 1.0 * t, -0.8 * t], axis=1))
    p2 = np.where(before[:, None], np.stack([0.25 - 4.0 * t, 0 * t], axis=1),
                  np.stack([0.25 + 1.5 * t, 0 * t], axis=1))
    return p1, p2


def _pure(tid: np.ndarray, player: np.ndarray) -> bool:
    """Every track holds one player only."""
    return all(len(set(player[tid == t].tolist())) == 1 for t in np.unique(tid))


def test_swap_at_collision_is_undone() -> None:
    p1, p2 = _collision()
    tid, fr, xy, lab, player = _table(p1, p2, swap_at=30)
    assert not _pure(tid, player)
    out, swaps = resolve_crossings(tid, fr, xy, lab, FPS, CONTACT)
    assert len(swaps) == 1
    a, b, s, cos, _ = swaps[0]
    assert {a, b} == {1, 2} and 27 <= s <= 33 and cos < -0.5
    wrong = np.flatnonzero(out != player)  # at most the frames at the contact itself
    assert len(wrong) <= 4 and np.all(np.abs(fr[wrong] - 30) <= 2)


def test_collision_without_swap_is_untouched_by_the_contact_rule() -> None:
    p1, p2 = _collision()
    tid, fr, xy, lab, player = _table(p1, p2, swap_at=None)
    out, swaps = resolve_crossings(tid, fr, xy, lab, FPS, CONTACT)
    assert swaps == [] and np.array_equal(out, tid)
    # the straight-line (cv) rule reads a bounce as a swap: the known limit of that rule, one
    # reason the resolver is off by default in track_game
    out, swaps = resolve_crossings(tid, fr, xy, lab, FPS, CrossingConfig(rule="cv"))
    assert len(swaps) == 1 and not _pure(out, player)


def test_pass_with_swap_is_undone_by_the_cv_rule() -> None:
    p1, p2 = _crossing()
    tid, fr, xy, lab, player = _table(p1, p2, swap_at=30)
    out, swaps = resolve_crossings(tid, fr, xy, lab, FPS, CrossingConfig(rule="cv"))
    assert len(swaps) == 1 and _pure(out, player)
    assert swaps[0][4] < 0.5 * swaps[0][3]


def test_pass_without_swap_is_untouched() -> None:
    p1, p2 = _crossing()
    tid, fr, xy, lab, _ = _table(p1, p2, swap_at=None)
    for cfg in (CrossingConfig(rule="cv"), CrossingConfig(rule="contact", cv_ok_m=0.1)):
        out, swaps = resolve_crossings(tid, fr, xy, lab, FPS, cfg)
        assert swaps == [] and np.array_equal(out, tid)


def test_parallel_skate_is_untouched() -> None:
    t = np.arange(90) / FPS
    p1 = np.stack([4.0 * t, np.zeros_like(t)], axis=1)
    p2 = np.stack([4.0 * t, np.full_like(t, 0.7)], axis=1)  # 0.7 m apart, same velocity, 3 s
    tid, fr, xy, lab, _ = _table(p1, p2, swap_at=None, noise=0.1)
    for cfg in (CONTACT, CrossingConfig()):
        out, swaps = resolve_crossings(tid, fr, xy, lab, FPS, cfg)
        assert swaps == [] and np.array_equal(out, tid)
    # a short side-by-side stretch (under max_close_frames) between diverging paths: no swap either
    p2 = np.stack([4.0 * t, 0.7 + 3.0 * np.clip(t - 1.5, 0, None) + 3.0 * np.clip(0.5 - t, 0, None)], axis=1)
    tid, fr, xy, lab, _ = _table(p1, p2, swap_at=None, noise=0.1)
    for cfg in (CONTACT, CrossingConfig()):
        out, swaps = resolve_crossings(tid, fr, xy, lab, FPS, cfg)
        assert swaps == [] and np.array_equal(out, tid)


def test_other_team_pairs_are_left_to_class_splitting() -> None:
    p1, p2 = _collision()
    tid, fr, xy, lab, player = _table(p1, p2, swap_at=30, labels=("light", "dark"))
    # each track's rows are half light, half dark: no settled class → nothing to resolve
    out, swaps = resolve_crossings(tid, fr, xy, lab, FPS, CONTACT)
    assert swaps == [] and np.array_equal(out, tid)
    out, swaps = resolve_crossings(tid, fr, xy, lab, FPS, CrossingConfig(rule="contact", same_class_only=False))
    assert len(swaps) == 1 and _pure(out, player)


def test_swap_with_one_track_missing_through_the_contact() -> None:
    p1, p2 = _collision()
    tid, fr, xy, lab, player = _table(p1, p2, swap_at=30)
    keep = ~((tid == 2) & (fr >= 30) & (fr <= 31))  # one box for both for two frames
    out, swaps = resolve_crossings(tid[keep], fr[keep], xy[keep], lab[keep], FPS, CONTACT)
    assert len(swaps) == 1
    # only rows at the contact itself may keep the other id
    wrong = np.flatnonzero(out != player[keep])
    assert len(wrong) <= 4 and np.all(np.abs(fr[keep][wrong] - 30) <= 2)


def test_no_rink_positions_change_nothing() -> None:
    p1, p2 = _crossing()
    tid, fr, xy, lab, _ = _table(p1, p2, swap_at=30)
    out, swaps = resolve_crossings(tid, fr, np.full_like(xy, np.nan), lab, FPS)
    assert swaps == [] and np.array_equal(out, tid)
    out, swaps = resolve_crossings(tid[:0], fr[:0], xy[:0], lab[:0], FPS)
    assert swaps == [] and len(out) == 0


def test_bad_input_and_config() -> None:
    p1, p2 = _crossing()
    tid, fr, xy, lab, _ = _table(p1, p2, swap_at=30)
    with pytest.raises(TrackingInputError):
        resolve_crossings(tid, fr[:-1], xy, lab, FPS)
    with pytest.raises(TrackingInputError):
        resolve_crossings(tid, fr, xy, lab, 0.0)
    with pytest.raises(InvalidArgumentError):
        CrossingConfig(close_m=0.0)
    with pytest.raises(InvalidArgumentError):
        CrossingConfig(min_side_rows=1)


def test_track_game_runs_the_resolver_only_when_asked() -> None:
    from tasks.tracking import COLUMNS, track_game
    from tasks.tracking.metrics import evaluate_tracks
    from tasks.tracking.simulate import DetectionNoise, detections_from_truth, simulate_game

    g = simulate_game(5, n_frames=60, camera="panning", width=640, height=360, n_per_team=3)
    dets, _, feats = detections_from_truth(g, DetectionNoise(), seed=5)
    off = track_game(dets, feats, g.H, g.fps, crossing=False)
    assert "crossing_swaps" not in off.attrs["counters"]
    assert "crossing_swaps" not in track_game(dets, feats, g.H, g.fps).attrs["counters"]  # off by default
    for cfg in (True, CrossingConfig(rule="appearance")):
        on = track_game(dets, feats, g.H, g.fps, crossing=cfg)
        assert list(on.columns) == COLUMNS
        assert isinstance(on.attrs["counters"]["crossing_swaps"], int)
        assert evaluate_tracks(g.objects, on)["idf1"] >= evaluate_tracks(g.objects, off)["idf1"] - 0.05
