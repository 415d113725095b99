"""Impact benchmark (issue 6): closing velocity on scripted collisions and contact candidates.

Positions: "truth boxes + realistic noise" (``benchmarks/velocity.py:truth_boxes_source``, the
same rng per clip as ``benchmarks/velocity.py``, so the figures are comparable), velocities by
the default estimator (Kalman CA). The prepared inputs (tracks, H, velocities) are cached per
clip under ``data/bench/impacts/prep`` so that variants of :func:`tasks.impacts.find_impacts`
can be compared in seconds.

Closing velocity: the scripted impacts are given as upstream events (contact frame + players);
MAE against the oracle's closing velocity (``impacts.parquet``). Candidates: recall over the
scripted impacts, precision over all candidates against all truth impacts (scripted or not),
same pair (boards: same player), contact frame within ``--tol`` frames.

Recall is reported over all scripted impacts, over the "observable" ones (every player has
≥ 6 track rows in the 20 frames up to contact) and over those "in view" (every player is in the
picture, oracle visibility ≥ 0.3, on ≥ 6 of those frames: :func:`in_view`, independent of the
pipeline). ``--diagnose CSV`` says, per scripted impact, which stage lost it (:func:`diagnose`).
``truth_contact_source`` (and its 1 px / 3 px noisy variants) gives the truth-boxes rows with the
oracle's true contact point as the tracks' foot point (run with ``foot_point="tracker"``
variants): the ceiling of a contact-point detector (docs/benchmarks/impacts.md, round 6).

Round 8 (issue 6, session 7) tunes on the pool of every seed looked at before (``--pool``:
9101–9116, 9301–9306, 9401–9406 and 9501–9504, each set with its own rendered clips and chain
cache, :data:`POOL_SETS`; ``--sets`` for others) and prints each set, the pool and a markdown
table. Round 9 (session 8) adds the second-stage candidate scorer (``ImpactConfig(scorer=…)``,
trained and cross-validated by ``benchmarks/impacts_scorer.py``; variants ``r9: …``).
Earlier rounds tuned on seeds 9101–9116 and reported on held-out seeds:

    .venv/bin/python benchmarks/impacts.py --seeds 9101-9116            # tuning
    .venv/bin/python benchmarks/impacts.py --seeds 9201-9212            # held-out
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import pickle
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.velocity import (  # noqa: E402
    ClipInput,
    _noisy_homographies,
    _tracks_from_objects,
    ensure_clip,
    run_estimators,
    truth_boxes_source,
)
from tasks.impacts import find_impacts  # noqa: E402
from tasks.rink import RinkTemplate  # noqa: E402
from tasks.synth.config import ClipConfig  # noqa: E402
from tasks.synth.truth import load_truth  # noqa: E402
from tasks.velocity.bands import BANDS, bands_of  # noqa: E402

FPS = 30.0
DEFAULT_METHOD = {"kalman-ca (default)": {"method": "kalman"}}


def parse_seeds(text: str) -> list[int]:
    """``9101-9116`` or ``9101,9102`` (or a mix) → list of seeds."""
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def prepare(seed: int, cam: str, cache: Path, prep: Path, n_frames: int = 450,
            source: str = "truth-boxes", video: bool = False, cache_tag: str | None = None) -> dict[str, Any]:
    """One clip's inputs to find_impacts (cached pickle): tracks, H, velocities, truth.

    ``source``: ``truth-boxes`` or ``module:function`` (e.g.
    ``benchmarks.velocity_pipeline:pipeline_source``, the chain from pixels; needs ``video``).
    ``cache_tag``: use the prepared clips of that code hash (e.g. ``5c610dbe``, round 4's tracker)
    instead of the current ``source.cache_tag()``.
    """
    tag = "" if source == "truth-boxes" else "_" + hashlib.sha1(source.encode()).hexdigest()[:8]
    fn_obj = None
    if source != "truth-boxes":
        mod, _, fn = source.partition(":")
        fn_obj = getattr(importlib.import_module(mod), fn)
        # a source whose output follows the current code (e.g. retrack_source) names that code's hash
        if cache_tag is not None:
            tag += "_" + cache_tag
        elif callable(getattr(fn_obj, "cache_tag", None)):
            tag += "_" + str(fn_obj.cache_tag())
    path = prep / f"game_{cam}_s{seed}_{n_frames}{tag}.pkl"
    if path.exists():
        with path.open("rb") as fh:
            out: dict[str, Any] = pickle.load(fh)
        return out
    cfg = ClipConfig(scenario="game", camera=cam, seed=seed, n_frames=n_frames, fps=30)
    tdir, vid = ensure_clip(cfg, cache, video)
    truth = load_truth(tdir)
    rng = np.random.default_rng([seed, 7])  # as benchmarks/velocity.py
    if source == "truth-boxes":
        inp = truth_boxes_source(tdir, None, rng)
    else:
        assert fn_obj is not None
        inp = fn_obj(tdir, vid, rng)
    vel = run_estimators(inp, FPS, DEFAULT_METHOD)["kalman-ca (default)"]
    out = {"clip": cfg.clip_id, "tracks": inp.tracks, "H": inp.H, "vel": vel,
           "impacts": truth.impacts, "rink": truth.meta["rink"],
           "objects": truth.objects[["frame", "object_id", "team", "role", "x_m", "y_m", "vx_mps", "vy_mps",
                                     "height_m", "visibility"]]}
    prep.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".partial")
    with tmp.open("wb") as fh:
        pickle.dump(out, fh)
    tmp.rename(path)
    return out


def truth_contact_source(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                         box_sigma_px: float = 1.5, lm_sigma_px: float = 1.0, min_visibility: float = 0.3,
                         exact_h: bool = True, contact_sigma_px: float = 0.0) -> ClipInput:
    """The truth-boxes rows (``benchmarks/velocity.py:truth_boxes_source``: same rng draws, same
    visible rows, same noisy boxes) but each row's foot point (``foot_u_px`` / ``foot_v_px``) is
    the oracle's true skate contact point and H the exact homographies (``exact_h``; else the
    same landmark-fitted H as truth boxes). With ``find_impacts(..., foot_point="tracker")`` it
    is the ceiling of a perfect contact-point detector with perfect identities; with the
    default (``boxes``) it gives the truth-boxes figures on exact H."""
    truth = load_truth(truth_dir)
    H_fit, rmse = _noisy_homographies(truth, rng, lm_sigma_px)  # drawn first, as truth_boxes_source
    H = truth.homographies() if exact_h else H_fit
    obj = truth.objects[(truth.objects["visibility"] >= min_visibility) & np.isfinite(truth.objects["x1"])]
    obj = obj[obj["role"] != "referee"].sort_values(["object_id", "frame"]).reset_index(drop=True)
    boxes = obj[["x1", "y1", "x2", "y2"]].to_numpy(float) + rng.normal(0, box_sigma_px, (len(obj), 4))
    uv = obj[["foot_u_px", "foot_v_px"]].to_numpy(float)
    if contact_sigma_px > 0:  # drawn after the boxes, so boxes and H stay those of truth boxes
        uv = uv + rng.normal(0, contact_sigma_px, uv.shape)
    return ClipInput(_tracks_from_objects(obj, uv, boxes, H), H, None if exact_h else rmse,
                     (int(truth.meta["width"]), int(truth.meta["height"])))


def truth_contact_noisy_source(truth_dir: Path, video: Path | None, rng: np.random.Generator) -> ClipInput:
    """:func:`truth_contact_source` with N(0, 3 px) per axis on the contact points (a
    contact-point detector's jitter, independent per frame)."""
    return truth_contact_source(truth_dir, video, rng, contact_sigma_px=3.0)


def truth_contact_1px_source(truth_dir: Path, video: Path | None, rng: np.random.Generator) -> ClipInput:
    """:func:`truth_contact_source` with N(0, 1 px) per axis on the contact points."""
    return truth_contact_source(truth_dir, video, rng, contact_sigma_px=1.0)


def truth_contact_2px_source(truth_dir: Path, video: Path | None, rng: np.random.Generator) -> ClipInput:
    """:func:`truth_contact_source` with N(0, 2 px) per axis on the contact points."""
    return truth_contact_source(truth_dir, video, rng, contact_sigma_px=2.0)


def truth_contact_fit_h_source(truth_dir: Path, video: Path | None, rng: np.random.Generator) -> ClipInput:
    """:func:`truth_contact_source` on the landmark-fitted H of truth boxes (not the exact one)."""
    return truth_contact_source(truth_dir, video, rng, exact_h=False)


def retrack_merge_source(truth_dir: Path, video: Path | None, rng: np.random.Generator) -> ClipInput:
    """``benchmarks.velocity_pipeline:retrack_source`` with the tracker's merge-aware update on
    (``TrackerConfig(merge_iou=0.5, merge_team_cost=1.0)``, the best tuning row of
    docs/benchmarks/tracking.md; default off): at a contact the box covering both players goes
    to the track whose team matches it and the hidden player's track is predicted through."""
    from benchmarks.velocity_pipeline import retrack_source
    from tasks.tracking.tracker import TrackerConfig

    return retrack_source(truth_dir, video, rng, config=TrackerConfig(merge_iou=0.5, merge_team_cost=1.0))


def retrack_rinkjump_source(truth_dir: Path, video: Path | None, rng: np.random.Generator) -> ClipInput:
    """``benchmarks.velocity_pipeline:retrack_source`` with the splitter's rink-jump cut on at a
    tight slack (``SplitConfig(rink_max_speed_mps=12, rink_slack_m=0.8)``; default off, slack
    3 m): a track whose foot point steps > 0.8 m + 12 m/s · Δt between consecutive rows — the
    identity switches inside pre-impact windows of issue 6 round 7 — is cut there."""
    from benchmarks.velocity_pipeline import retrack_source
    from tasks.tracking.splitting import SplitConfig

    return retrack_source(truth_dir, video, rng, split=SplitConfig(rink_max_speed_mps=12.0, rink_slack_m=0.8))


def _retrack_tag() -> str:
    from benchmarks.velocity_pipeline import retrack_tag

    return retrack_tag()


retrack_merge_source.cache_tag = _retrack_tag  # type: ignore[attr-defined]
retrack_rinkjump_source.cache_tag = _retrack_tag  # type: ignore[attr-defined]


def _key(a: Any, b: Any) -> tuple[int, int]:
    a, b = int(a), (-1 if pd.isna(b) else int(b))
    return (min(a, b), max(a, b)) if b >= 0 else (a, -1)


def match_candidates(cand: pd.DataFrame, timp: pd.DataFrame, tol: int) -> dict[str, Any]:
    """Per-candidate truth match and per-truth found flags (same pair, |Δframe| ≤ tol)."""
    tk = [(_key(r.object_a, r.object_b), int(r.frame), bool(r.scripted)) for r in timp.itertuples()]
    ck = [(_key(r.track_a, r.track_b), int(r.frame)) for r in cand.itertuples()]
    c_hit = [any(k == t and abs(f - tf) <= tol for t, tf, _ in tk) for k, f in ck]
    t_found = [any(k == t and abs(f - tf) <= tol for k, f in ck) for t, tf, _ in tk]
    return {"c_hit": c_hit, "t_found": t_found, "t_scripted": [s for _, _, s in tk]}


def observable(tracks: pd.DataFrame, timp: pd.DataFrame, window: int = 20, need: int = 6) -> list[bool]:
    """Per truth impact: every player involved has ≥ ``need`` rows in ``tracks`` over the
    ``window`` frames up to contact (a player outside the picture cannot be measured)."""
    return _seen_before(tracks, "track_id", timp, window, need)


def _seen_before(rows: pd.DataFrame, id_col: str, timp: pd.DataFrame, window: int, need: int) -> list[bool]:
    """Per truth impact: each involved id (object_a / object_b; < 0 = none, e.g. the boards)
    has ≥ ``need`` frames of ``rows`` (by ``id_col``) in the ``window`` frames up to contact."""
    seen = {int(t): g.to_numpy() for t, g in rows.groupby(id_col)["frame"]}
    out = []
    for r in timp.itertuples():
        ok = True
        for oid in (r.object_a, r.object_b):
            if oid < 0:
                continue
            f = seen.get(int(oid), np.zeros(0, dtype=np.int64))
            ok &= int(((f >= r.frame - window) & (f <= r.frame)).sum()) >= need
        out.append(bool(ok))
    return out


def in_view(objects: pd.DataFrame, timp: pd.DataFrame, window: int = 20, need: int = 6,
            min_visibility: float = 0.3) -> list[bool]:
    """Per truth impact: every player involved is in the picture (oracle visibility ≥
    ``min_visibility``) on ≥ ``need`` of the ``window`` + 1 frames up to contact — the
    pipeline-independent denominator of "recall in view" (round 6): an impact off the picture
    (e.g. a panning camera's opening collision, scripted before the camera turns to it) cannot
    be measured by any method from this video. :func:`observable` instead asks the tracks,
    so its denominator shrinks when the chain loses a visible player."""
    return _seen_before(objects[objects["visibility"] >= min_visibility], "object_id", timp, window, need)


def upstream_events(clip: str, scripted: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({
        "event_id": [f"t{i}" for i in range(len(scripted))], "game_id": clip,
        "frame": scripted["frame"].to_numpy(), "player_a_track_id": scripted["object_a"].to_numpy(),
        "player_b_track_id": [None if b < 0 else int(b) for b in scripted["object_b"]],
        "contact_type": ["shoulder" if b >= 0 else "boards" for b in scripted["object_b"]],
    })


#: issue 6 round 13b: a variant key (not an ImpactConfig field) gating the hand rules' candidates by a
#: scorer's probability: {"scorer": PATH, "min_probability": P}; see :func:`_find_candidates`
R13_GATE = "r13_gate"


def _find_candidates(c: dict[str, Any], rink: RinkTemplate, kw: dict[str, Any]) -> tuple[pd.DataFrame, Any]:
    """find_impacts' candidates of one clip; with ``kw[R13_GATE]`` (round 13b) the candidates of the
    other options (the hand rules) are kept unless the scorer's probability of the nearest same-pair
    candidate of its own (loose) generation within 4 frames is below ``min_probability``
    (:func:`tasks.impacts.scorer.gate_by_probability`)."""
    gate = kw.get(R13_GATE)
    kw = {k: v for k, v in kw.items() if k != R13_GATE}
    cand, pim = find_impacts(c["tracks"], c["vel"], FPS, rink, None, game_id=c["clip"], **kw)
    if gate is None:
        return cand, pim
    from tasks.impacts import candidate_features
    from tasks.impacts.scorer import gate_by_probability

    loose, _ = find_impacts(c["tracks"], c["vel"], FPS, rink, None, game_id=c["clip"], H=kw.get("H"),
                            scorer=str(gate["scorer"]), scorer_threshold=0.0)
    return gate_by_probability(cand, candidate_features(loose), float(gate["min_probability"])), pim


def evaluate(clips: list[dict[str, Any]], variants: dict[str, dict[str, Any]], tol: int = 6,
             closing: bool = True, cands: bool = True,
             transform: Callable[[pd.DataFrame], pd.DataFrame] | None = None) -> dict[str, Any]:
    """Closing-velocity errors and candidate recall / precision of each find_impacts variant."""
    res: dict[str, Any] = {}
    for name, kw in variants.items():
        rows: list[dict[str, Any]] = []
        tp = nc = found = n_scr = n_obs = found_obs = n_view = found_view = 0
        by_band: dict[str, list[int]] = {b: [0, 0] for b in BANDS}  # in-view scripted: [n, found] by true closing
        cand_rows: list[pd.DataFrame] = []
        t0 = time.perf_counter()
        for c in clips:
            rink = RinkTemplate.from_dict(c["rink"])
            timp = c["impacts"]
            scripted = timp[timp["scripted"]].reset_index(drop=True)
            kw2 = {k: (c["H"] if v == "H" else v) for k, v in kw.items()}
            if closing and len(scripted):
                ev = upstream_events(c["clip"], scripted)
                imp, _ = find_impacts(c["tracks"], c["vel"], FPS, rink, ev, game_id=c["clip"], candidates=False,
                                      on_unmatched="drop", **{k: v for k, v in kw2.items() if k != R13_GATE})
                j = imp.merge(scripted.assign(upstream_event_id=ev["event_id"].to_numpy()),
                              on="upstream_event_id", suffixes=("", "_true"))
                for r in j.itertuples():
                    rows.append({"clip": c["clip"], "kind": r.kind, "frame": r.frame, "a": r.object_a,
                                 "b": r.object_b, "true": r.closing_velocity_mps_true, "est": r.closing_velocity_mps,
                                 "ci95": r.closing_velocity_ci95_mps})
            if cands:
                cand, _ = _find_candidates(c, rink, kw2)
                m = match_candidates(cand, timp, tol)
                tp += sum(m["c_hit"])
                nc += len(cand)
                found += sum(f for f, s in zip(m["t_found"], m["t_scripted"], strict=True) if s)
                n_scr += sum(m["t_scripted"])
                obs = observable(c["tracks"], timp)
                n_obs += sum(o for o, sc in zip(obs, m["t_scripted"], strict=True) if sc)
                found_obs += sum(f for f, o, sc in zip(m["t_found"], obs, m["t_scripted"], strict=True) if sc and o)
                view = in_view(c["objects"], timp)
                n_view += sum(v for v, sc in zip(view, m["t_scripted"], strict=True) if sc)
                found_view += sum(f for f, v, sc in zip(m["t_found"], view, m["t_scripted"], strict=True) if sc and v)
                bands = bands_of(np.clip(timp["closing_velocity_mps"].to_numpy(float), 0.0, None))
                for f, v, sc, b in zip(m["t_found"], view, m["t_scripted"], bands, strict=True):
                    if sc and v and b in by_band:
                        by_band[b][0] += 1
                        by_band[b][1] += int(f)
                ratio = cand.attrs.get("impulse_ratio", {})
                brake = cand.attrs.get("brake_ratio", {})
                cand_rows.append(cand.assign(clip=c["clip"], hit=m["c_hit"],
                                             impulse_ratio=[ratio.get(i, np.nan) for i in cand["impact_id"]],
                                             brake_ratio=[brake.get(i, np.nan) for i in cand["impact_id"]]))
                # which scripted truth impacts each candidate finds (for threshold sweeps)
                tk = [(_key(r.object_a, r.object_b), int(r.frame)) for r in timp.itertuples()]
                finds = [[j for j, (t, tf) in enumerate(tk) if timp["scripted"].iloc[j] and t == _key(r.track_a, r.track_b)
                          and abs(int(r.frame) - tf) <= tol] for r in cand.itertuples()]
                cand_rows[-1]["finds"] = [[f"{c['clip']}:{j}" for j in fl] for fl in finds]
                # the oracle closing of the truth impact each candidate matches (nearest in time; round 9)
                cand_rows[-1]["closing_true"] = [
                    min(((abs(int(r.frame) - tf), float(cv)) for t, tf, cv in zip(
                        (x[0] for x in tk), (x[1] for x in tk), timp["closing_velocity_mps"], strict=True)
                        if t == _key(r.track_a, r.track_b) and abs(int(r.frame) - tf) <= tol),
                        default=(0, np.nan))[1] for r in cand.itertuples()]
        cr = pd.DataFrame(rows)
        out: dict[str, Any] = {"seconds": time.perf_counter() - t0}
        if len(cr):
            cr["err"] = cr["est"] - cr["true"]
            out.update(_closing_stats(cr))
        if cands:
            out["candidates"] = _candidate_stats(found, n_scr, found_obs, n_obs, found_view, n_view, tp, nc, by_band)
        out["closing_rows"] = cr
        out["cand_rows"] = pd.concat(cand_rows, ignore_index=True) if cand_rows else pd.DataFrame()
        res[name] = out
    return res


def _closing_stats(cr: pd.DataFrame) -> dict[str, Any]:
    """``closing_<kind>`` summaries (n, MAE, median, p90, bias, within 0.3, CI95 coverage) of
    closing rows with ``err`` / ``ci95`` columns, per kind and over all."""
    out: dict[str, Any] = {}
    for kind, g in [("all", cr), *cr.groupby("kind")]:
        e = g["err"].abs()
        out[f"closing_{kind}"] = {"n": len(g), "mae": float(e.mean()), "median": float(e.median()),
                                  "p90": float(e.quantile(0.9)), "bias": float(g["err"].mean()),
                                  "within_0.3": float((e <= 0.3).mean()),
                                  "ci95_cover": float((e <= g["ci95"]).mean())}
    return out


def _candidate_stats(found: int, n_scr: int, found_obs: int, n_obs: int, found_view: int, n_view: int, tp: int,
                     nc: int, by_band: dict[str, list[int]] | None = None) -> dict[str, Any]:
    """Candidate recall (all scripted, observable, in view), precision, and the in-view recall by
    the impact's true closing-velocity band (``in_view_by_band``: band → {n, found, recall})."""
    out: dict[str, Any] = {
        "recall": found / max(n_scr, 1), "found": found, "n_scripted": n_scr,
        "recall_observable": found_obs / max(n_obs, 1), "found_observable": found_obs, "n_observable": n_obs,
        "recall_in_view": found_view / max(n_view, 1), "found_in_view": found_view, "n_in_view": n_view,
        "precision": tp / max(nc, 1), "tp": tp, "n_cand": nc}
    if by_band is not None:
        out["in_view_by_band"] = {b: {"n": n, "found": f, "recall": f / n if n else float("nan")}
                                  for b, (n, f) in by_band.items()}
    return out


def pool_results(per_set: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Pool :func:`evaluate` results of several clip sets (same variants): closing rows are
    concatenated and summarised again, candidate counts summed (issue 6 round 8: tune on every
    seed already looked at, ~76 clips, so that a handful of outliers decide less)."""
    first = next(iter(per_set.values()))
    pooled: dict[str, Any] = {}
    for name in first:
        outs = [r[name] for r in per_set.values()]
        out: dict[str, Any] = {"seconds": float(sum(o["seconds"] for o in outs))}
        crs = [o["closing_rows"] for o in outs if len(o["closing_rows"])]
        cr = pd.concat(crs, ignore_index=True) if crs else pd.DataFrame()
        if len(cr):
            out.update(_closing_stats(cr))
        cs = [o["candidates"] for o in outs if "candidates" in o]
        if cs:
            bb = {b: [sum(c["in_view_by_band"][b]["n"] for c in cs), sum(c["in_view_by_band"][b]["found"] for c in cs)]
                  for b in BANDS} if all("in_view_by_band" in c for c in cs) else None
            tot = {k: sum(c[k] for c in cs) for k in (
                "found", "n_scripted", "found_observable", "n_observable", "found_in_view", "n_in_view", "tp", "n_cand")}
            out["candidates"] = _candidate_stats(
                tot["found"], tot["n_scripted"], tot["found_observable"], tot["n_observable"], tot["found_in_view"],
                tot["n_in_view"], tot["tp"], tot["n_cand"], by_band=bb)
        out["closing_rows"] = cr
        crows = [o["cand_rows"] for o in outs if len(o["cand_rows"])]
        out["cand_rows"] = pd.concat(crows, ignore_index=True) if crows else pd.DataFrame()
        pooled[name] = out
    return pooled


#: issue 6 round 9: the candidate generation the scorer is trained on (hand gates off, stop
#: candidates on, longer refine / boards-stop reach) and where the round's scorer is written
R9_LOOSE: dict[str, Any] = {"min_impulse_ratio": 0.0, "max_miss_distance_m": None, "max_brake_ratio": None,
                            "stop_candidates": True, "refine_max_frames": 20, "boards_stop_reach_frames": 20}
R9_SCORER = ROOT / "models" / "impact_scorer.json"  # = data/bench/impacts_r9/impact_scorer.json, shipped
#: issue 6 round 11: the candidate scorer on the v2 features (+ the contact-break evidence,
#: tasks.impacts.core.impulse_break), trained by benchmarks/impacts_scorer.py --features v2 on
#: truth-box and pixel sets; the candidate file (git-ignored) until the lead copies it to models/
R11_SCORER = ROOT / "data" / "bench" / "impacts_r11" / "impact_scorer_v2.json"

#: issue 6 round 12: the closing options chosen on the pixel tuning sets 9901–9906 / 10001–10006 — the
#: pre-impact line on the rows of one straight path (MSAC, 0.5 m) and the closing model's mean over
#: the impact parameter's uncertainty (flat, truncated to a touch), kept to the upstream events so that
#: the candidates (and the scorer's inputs) stay exactly as without them
R12_CLOSING: dict[str, Any] = {"pre_inlier_m": 0.5, "closing_geometry": "posterior", "candidate_closing": False}

#: issue 6 round 14: the impulse direction weighted more (noise 2 m/s instead of 4) and its post-contact
#: line started at the contact frame (gap 0 instead of 2), kept to the upstream events (candidates unchanged)
R14_CLOSING: dict[str, Any] = {"closing_impulse_noise_mps": 2.0, "closing_impulse_gap_frames": 0,
                               "candidate_closing": False}

#: issue 6 round 8: the pool of every seed looked at before (label, seeds, rendered clips, chain cache)
POOL_SETS = ("9101-9116@data/bench/impacts/video@data/bench/velocity/chain_r6;"
             "9301-9306@data/bench/impacts/video@data/bench/velocity/chain_r6;"
             "9401-9406@data/bench/impacts/video@data/bench/velocity/chain_r6;"
             "9501-9504@data/bench/impacts_r7/video@data/bench/impacts_r7/chain")


def parse_sets(text: str) -> list[tuple[str, list[int], Path, str]]:
    """``SEEDS@CACHE@CHAIN;…`` → (label = SEEDS, seeds, rendered-clip folder, chain cache) per set."""
    out = []
    for part in text.split(";"):
        if not part.strip():
            continue
        seeds, cache, chain = part.strip().split("@")
        out.append((seeds, parse_seeds(seeds), ROOT / cache if not Path(cache).is_absolute() else Path(cache), chain))
    return out


def diagnose(clips: list[dict[str, Any]], kw: dict[str, Any], cache: Path, tol: int = 6, window: int = 20,
             need: int = 6) -> pd.DataFrame:
    """One row per scripted truth impact: found or not, and per player (a, b) what the chain
    saw over the ``window`` frames up to contact: truth-visible rows (visibility ≥ 0.3), raw
    detections matching the truth box (IoU ≥ 0.5, from the chain cache's ``chunks.npz`` where
    there is one), frames with a stabilised H, measured and interpolated track rows, the
    track's first frame, and whether a measured row lies within 2 frames of contact; plus the
    nearest same-pair candidate of the variant (``kw``) and of the same variant with every
    candidate filter off."""
    relaxed = {**kw, "min_impulse_ratio": 0.0, "max_miss_distance_m": None, "refine_max_frames": 30}
    rows: list[dict[str, Any]] = []
    for c in clips:
        rink = RinkTemplate.from_dict(c["rink"])
        timp = c["impacts"]
        kw2 = {k: (c["H"] if v == "H" else v) for k, v in kw.items()}
        kw3 = {k: (c["H"] if v == "H" else v) for k, v in relaxed.items()}
        cand, _ = find_impacts(c["tracks"], c["vel"], FPS, rink, None, game_id=c["clip"], **kw2)
        cand_r, _ = find_impacts(c["tracks"], c["vel"], FPS, rink, None, game_id=c["clip"], **kw3)
        m = match_candidates(cand, timp, tol)
        obs = observable(c["tracks"], timp, window, need)
        det = _chunk_detections(c["clip"], cache)
        tdir = cache / f"{c['clip']}.truth"
        obj = load_truth(tdir).objects if tdir.exists() else c["objects"].assign(x1=np.nan, y1=np.nan, x2=np.nan,
                                                                                   y2=np.nan)
        Hok = np.isfinite(np.asarray(c["H"], float)).all(axis=(1, 2))
        tr = c["tracks"]
        for j, r in enumerate(timp.itertuples()):
            if not r.scripted:
                continue
            f = int(r.frame)
            key = _key(r.object_a, r.object_b)
            row: dict[str, Any] = {"clip": c["clip"], "frame": f, "kind": r.kind, "a": int(r.object_a),
                                   "b": int(r.object_b), "closing_true": float(r.closing_velocity_mps),
                                   "found": bool(m["t_found"][j]), "observable": bool(obs[j]),
                                   "H_rows": int(Hok[max(0, f - window):f + 1].sum())}
            for name, cc in (("cand", cand), ("relaxed", cand_r)):
                same = [int(x.frame) - f for x in cc.itertuples() if _key(x.track_a, x.track_b) == key]
                row[f"{name}_offset"] = min(same, key=abs) if same else None
            for side, oid in (("a", r.object_a), ("b", r.object_b)):
                if oid < 0:
                    continue
                o = obj[(obj["object_id"] == oid) & (obj["frame"] >= f - window) & (obj["frame"] <= f)]
                vis = o[(o["visibility"] >= 0.3) & np.isfinite(o["x1"])]
                row[f"{side}_vis"] = len(vis)
                if det is not None and len(vis):
                    n_det = 0
                    for vr in vis.itertuples():
                        d = det.get(int(vr.frame))
                        if d is not None and len(d):
                            tb = np.array([[vr.x1, vr.y1, vr.x2, vr.y2]], float)
                            n_det += int(_iou_1n(tb, d).max() >= 0.5)
                    row[f"{side}_det"] = n_det
                g = tr[(tr["track_id"] == oid)]
                interp = g["interpolated"].fillna(False).astype(bool) if "interpolated" in g else pd.Series(False, g.index)
                w = (g["frame"] >= f - window) & (g["frame"] <= f)
                row[f"{side}_trk"] = int((w & ~interp).sum())
                row[f"{side}_interp"] = int((w & interp).sum())
                row[f"{side}_first"] = int(g["frame"].min()) if len(g) else None
                near = g[~interp & (g["frame"] - f).abs().le(2)]
                row[f"{side}_at_contact"] = bool(len(near))
            row["why"] = _why_missed(row, need, tol)
            rows.append(row)
    return pd.DataFrame(rows)


#: issue 6 round 11: the widest candidate rules tried (the loose generation + 1.5 m pair distance,
#: 30-frame refine / boards-stop reach, 20-frame merge reach, no de-duplication, no closing minimum)
R11_WIDE: dict[str, Any] = {**R9_LOOSE, "contact_distance_m": 1.5, "refine_max_frames": 30,
                            "boards_stop_reach_frames": 30, "merge_reach_frames": 20, "dedupe_window_s": None,
                            "min_closing_mps": 0.0}


def diagnose_selection(clips: list[dict[str, Any]], tol: int = 6, scorer: str | Path = R9_SCORER) -> pd.DataFrame:
    """One row per scripted truth impact (issue 6 round 11): found by the hand-gated rules
    (``default``), by the pipeline's ``scorer``, by the loose generation (``R9_LOOSE``, with and
    without de-duplication) and by :data:`R11_WIDE`; the nearest same-pair loose / wide candidate
    offset, the best matching loose candidate's scorer probability and features, whether each
    player has a track row within 2 frames of contact, and ``cause_rules`` / ``cause_scorer``:
    the first stage that lost it (:func:`_selection_cause`)."""
    rows: list[dict[str, Any]] = []
    runs_kw = {"default": {}, "scorer": {"scorer": str(scorer)}, "loose": R9_LOOSE,
               "loose_nodedupe": {**R9_LOOSE, "dedupe_window_s": None}, "wide": R11_WIDE}
    from tasks.impacts import candidate_features

    for c in clips:
        rink = RinkTemplate.from_dict(c["rink"])
        timp, tr = c["impacts"], c["tracks"]
        imps = {k: find_impacts(tr, c["vel"], FPS, rink, None, game_id=c["clip"], H=c["H"], **kw)[0]
                for k, kw in runs_kw.items()}
        fes = {k: candidate_features(v) for k, v in imps.items()}
        m = {k: match_candidates(v, timp, tol) for k, v in imps.items()}
        view = in_view(c["objects"], timp)
        for j, r in enumerate(timp.itertuples()):
            if not r.scripted:
                continue
            f, key = int(r.frame), _key(r.object_a, r.object_b)
            row: dict[str, Any] = {"clip": c["clip"], "frame": f, "kind": r.kind, "a": int(r.object_a),
                                   "b": int(r.object_b), "closing_true": float(r.closing_velocity_mps),
                                   "in_view": bool(view[j]), **{f"found_{k}": bool(m[k]["t_found"][j]) for k in m}}
            for k in ("loose_nodedupe", "wide"):
                fe = fes[k]
                offs = np.array([int(x.frame) - f for x in fe.itertuples() if _key(x.track_a, x.track_b) == key])
                row[f"{k}_off"] = int(offs[np.argmin(np.abs(offs))]) if len(offs) else None
            fe = fes["scorer"]
            same = fe[[_key(a, b) == key and abs(int(fr) - f) <= tol
                       for a, b, fr in zip(fe["track_a"], fe["track_b"], fe["frame"], strict=True)]] if len(fe) else fe
            row["scorer_pmax"] = float(same["probability"].max()) if len(same) else np.nan
            if len(same):
                best = same.loc[same["probability"].idxmax()]
                for q in ("rule", "closing_mps", "miss_distance_m", "min_seen_distance_m", "impulse_ratio",
                          "brake_ratio", "break_log_gain"):
                    row[f"s_{q}"] = best[q]
            for side, oid in (("a", r.object_a), ("b", r.object_b)):
                if oid >= 0:
                    row[f"{side}_at"] = bool(((tr["track_id"] == oid) & ((tr["frame"] - f).abs() <= 2)).any())
            row["cause_rules"] = _selection_cause(row, "default")
            row["cause_scorer"] = _selection_cause(row, "scorer")
            rows.append(row)
    return pd.DataFrame(rows)


def _selection_cause(row: dict[str, Any], col: str) -> str:
    """Why a :func:`diagnose_selection` row was not found by ``col`` (``default`` / ``scorer``)."""
    if row[f"found_{col}"]:
        return "found"
    if not row["in_view"]:
        return "not in view"
    if row["found_loose_nodedupe"] or row["found_loose"]:
        return "generated (loose), dropped by the hand gates" if col == "default" else \
            "generated (loose), below the scorer threshold"
    if row["found_wide"]:
        return "generated only by the wide rules"
    if row["kind"] == "player-player" and not (row.get("a_at", True) and row.get("b_at", True)):
        return "no candidate, a player has no track row at contact"
    if row["loose_nodedupe_off"] is not None:
        return "candidate off in time"
    return "no candidate"


def closing_outliers(clips: list[dict[str, Any]], kw: dict[str, Any], window: int = 20) -> pd.DataFrame:
    """One row per scripted truth impact on the upstream-event path (true contact frame): the
    closing error and where it comes from (issue 6 round 7). Per player: ``dv_*`` = |fitted
    pre-impact velocity − true velocity at contact|, ``lag_*`` = |mean true velocity over the
    ``window`` frames up to contact − true velocity at contact| (what a window average cannot
    see: braking or accelerating into the hit), ``noise_*`` = |fitted − that mean| (the
    positions: wrong rows, glitches), ``rows_*`` = positions in the fit; ``err_true_n`` = the
    closing of the fitted velocities along the *true* line of centres − the truth (≈ ``err``
    when the closing model's geometry is right)."""
    import tasks.impacts.core as core

    calls: list[tuple[Any, Any]] = []
    orig = core.pre_impact_velocity

    def spy(*a: Any, **k: Any) -> Any:
        out = orig(*a, **k)
        calls.append((k.get("track_id"), out))
        return out

    rows: list[dict[str, Any]] = []
    core.pre_impact_velocity = spy
    try:
        for c in clips:
            rink = RinkTemplate.from_dict(c["rink"])
            scripted = c["impacts"][c["impacts"]["scripted"]].reset_index(drop=True)
            kw2 = {k: (c["H"] if v == "H" else v) for k, v in kw.items()}
            obj = c["objects"].set_index(["object_id", "frame"]).sort_index()
            for i in range(len(scripted)):
                r = scripted.iloc[i]
                calls.clear()
                imp, _ = find_impacts(c["tracks"], c["vel"], FPS, rink, upstream_events(c["clip"], scripted.iloc[[i]]),
                                      game_id=c["clip"], candidates=False, on_unmatched="drop", **kw2)
                f, sides = int(r.frame), [("a", int(r.object_a))] + ([("b", int(r.object_b))] if r.object_b >= 0 else [])
                row: dict[str, Any] = {"clip": c["clip"], "frame": f, "kind": r.kind, "a": int(r.object_a),
                                       "b": int(r.object_b), "true": float(r.closing_velocity_mps),
                                       "est": float(imp["closing_velocity_mps"].iloc[0]) if len(imp) else np.nan}
                row["err"] = row["est"] - row["true"]
                fitted: dict[str, np.ndarray] = {}
                truth: dict[str, tuple[np.ndarray, np.ndarray]] = {}
                for (side, oid), (_, pre) in zip(sides, calls[:len(sides)], strict=False):
                    g = obj.loc[oid] if oid in obj.index.get_level_values(0) else None
                    if g is None or not len(g.loc[:f]):
                        continue
                    v_true = g.loc[:f, ["vx_mps", "vy_mps"]].to_numpy(float)[-1]
                    v_mean = g.loc[f - window:f, ["vx_mps", "vy_mps"]].to_numpy(float).mean(axis=0)
                    fitted[side], truth[side] = pre.v_mps, (g.loc[:f, ["x_m", "y_m"]].to_numpy(float)[-1], v_true)
                    row[f"dv_{side}"] = float(np.hypot(*(pre.v_mps - v_true)))
                    row[f"lag_{side}"] = float(np.hypot(*(v_mean - v_true)))
                    row[f"noise_{side}"] = float(np.hypot(*(pre.v_mps - v_mean)))
                    row[f"rows_{side}"] = int(pre.n_frames)
                if len(sides) == 2 and len(fitted) == 2:
                    d = truth["b"][0] - truth["a"][0]
                    n = d / max(float(np.hypot(*d)), 1e-9)
                    row["err_true_n"] = float((fitted["a"] - fitted["b"]) @ n) - row["true"]
                    row["rel_speed_true"] = float(np.hypot(*(truth["a"][1] - truth["b"][1])))
                    row["dist_true"] = float(np.hypot(*d))
                rows.append(row)
    finally:
        core.pre_impact_velocity = orig
    out = pd.DataFrame(rows)
    return out.reindex(out["err"].abs().sort_values(ascending=False).index) if len(out) else out


def _why_missed(row: dict[str, Any], need: int, tol: int) -> str:
    """The first stage of the chain that lost a scripted impact (a :func:`diagnose` row)."""
    if row["found"]:
        return "found"
    sides = ["a"] + (["b"] if row["b"] >= 0 else [])
    if any(row.get(f"{s}_vis", 0) < need for s in sides):
        return "not in view"
    if any(row.get(f"{s}_det", need) < need for s in sides):
        return "detector"
    if any(row.get(f"{s}_trk", 0) + row.get(f"{s}_interp", 0) < need for s in sides):
        return "tracking / identity"
    rel = row.get("relaxed_offset")
    if rel is not None and abs(rel) <= tol:
        return "filtered (pairs: impulse ratio / miss distance; boards: refine > 10 frames)"
    if not all(row.get(f"{s}_at_contact", False) for s in sides):
        return "gap at contact"
    if rel is not None:
        return "candidate off in time"
    return "no candidate"


def _iou_1n(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    x1 = np.maximum(a[:, 0], b[:, 0])
    y1 = np.maximum(a[:, 1], b[:, 1])
    x2 = np.minimum(a[:, 2], b[:, 2])
    y2 = np.minimum(a[:, 3], b[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    return np.asarray(inter / np.maximum(area, 1e-9), float)


def _chunk_detections(clip: str, cache: Path) -> dict[int, np.ndarray] | None:
    """frame → (N, 4) raw detector boxes of a clip from its chain-cache entry (None: no entry)."""
    import os

    root = Path(os.environ.get("RINKFLOW_CHAIN_CACHE", ROOT / "data" / "bench" / "velocity" / "chain"))
    found = sorted((d for d in root.glob(f"{clip}.default.*") if (d / "chunks.npz").exists()),
                   key=lambda d: d.stat().st_mtime)
    if not found:
        return None
    with np.load(found[-1] / "chunks.npz") as z:
        fr, xy = z["det_frame"], z["det_xyxy"].astype(float)
    return {int(k): xy[fr == k] for k in np.unique(fr)}


def sweep_impulse_ratio(cand_rows: pd.DataFrame, n_scripted: int,
                        thresholds: np.ndarray | None = None) -> pd.DataFrame:
    """Recall (scripted) and precision when player–player candidates with an impulse ratio
    below each threshold are dropped (NaN ratios are kept; boards candidates unaffected)."""
    ths = np.round(np.arange(0.0, 1.61, 0.1), 2) if thresholds is None else thresholds
    out = []
    for th in ths:
        r = cand_rows["impulse_ratio"].to_numpy(dtype=float)
        keep = ~(r < th)
        k = cand_rows[keep]
        found = {x for fl in k["finds"] for x in fl}
        out.append({"threshold": float(th), "recall": len(found) / max(n_scripted, 1),
                    "precision": float(k["hit"].mean()) if len(k) else float("nan"), "n_cand": len(k)})
    return pd.DataFrame(out)


#: the curves drawn: the old pipeline, and the new one before its impulse-ratio / miss filter
PLOT_CURVES = ("previous default", "default, no impulse-ratio / miss filter")


def plot_pr(curves: dict[str, pd.DataFrame], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    for name, c in curves.items():
        if name not in PLOT_CURVES:
            continue
        ax.plot(c["recall"], c["precision"], "o-", ms=3, label=name)
        for r in c.iloc[::3].itertuples():
            ax.annotate(f"{r.threshold:.1f}", (r.recall, r.precision), fontsize=6)
    ax.axhline(0.7, color="grey", lw=0.5, ls="--")
    ax.axvline(0.9, color="grey", lw=0.5, ls="--")
    ax.set_xlabel("recall (scripted impacts)")
    ax.set_ylabel("precision (vs all truth impacts)")
    ax.set_title("contact candidates: min impulse ratio sweep")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def print_results(res: dict[str, Any]) -> None:
    for name, out in res.items():
        parts = [f"{name:44s}"]
        for kind in ("player-player", "player-boards", "all"):
            r = out.get(f"closing_{kind}")
            if r:
                parts.append(f"{kind[7:] or kind}: MAE {r['mae']:.3f} (n={r['n']}, med {r['median']:.2f}, "
                             f"p90 {r['p90']:.2f}, bias {r['bias']:+.2f}, ≤0.3 {r['within_0.3']:.0%}, "
                             f"ci {r['ci95_cover']:.0%})")
        c = out.get("candidates")
        if c:
            parts.append(f"cand recall {c['recall']:.2f} ({c['found']}/{c['n_scripted']}; observable "
                         f"{c['recall_observable']:.2f} = {c['found_observable']}/{c['n_observable']}; in view "
                         f"{c['recall_in_view']:.2f} = {c['found_in_view']}/{c['n_in_view']}) "
                         f"precision {c['precision']:.2f} ({c['tp']}/{c['n_cand']})")
            if "in_view_by_band" in c:
                parts.append("in view by true closing band: " + ", ".join(
                    f"{b} {v['found']}/{v['n']}" for b, v in c["in_view_by_band"].items() if v["n"]))
        parts.append(f"[{out['seconds']:.0f} s]")
        print(" | ".join(parts), flush=True)


def table_rows(name: str, label: str, out: dict[str, Any]) -> str:
    """One markdown table row of a variant on a clip set: p–p and boards closing MAE (n;
    median / p90), CI95 coverage, recall (in view; observable), precision."""
    cells = [name, label]
    cover = []
    for kind in ("player-player", "player-boards"):
        r = out.get(f"closing_{kind}")
        cells.append(f"{r['mae']:.3f} ({r['n']}; {r['median']:.2f} / {r['p90']:.2f})" if r else "—")
        cover.append(f"{r['ci95_cover']:.0%}" if r else "—")
    cells.append(" / ".join(cover))
    c = out.get("candidates")
    if c:
        cells += [f"{c['recall']:.2f} ({c['found']}/{c['n_scripted']}; {c['recall_in_view']:.2f} = "
                  f"{c['found_in_view']}/{c['n_in_view']}; {c['recall_observable']:.2f})",
                  f"{c['precision']:.2f} ({c['tp']}/{c['n_cand']})"]
    else:
        cells += ["", ""]
    return "| " + " | ".join(cells) + " |"


#: issue 6 round 7 (session 6): boards fits trimmed at drifting end rows, candidates carried
#: up to 20 frames to the contact, the impact parameter averaged over 50 frames
R7: dict[str, Any] = {"H": "H", "boards_trim_sigma": 4.0, "refine_max_frames": 20, "impact_parameter_frames": 50}
#: issue 6 round 8 (session 7), chosen on the pool of 64 clips (--pool): merge candidates, the
#: pre-contact brake gate, the impulse direction fused only when physically possible, the
#: median impact parameter, the closing interval widened by the two directions' disagreement
R8: dict[str, Any] = {"H": "H", "merge_candidates": True, "merge_reach_frames": 10, "max_brake_ratio": 1.0,
                      "impulse_max_ratio": 2.0, "impact_parameter_stat": "median", "spread_ci": True}
#: the defaults before issue 6's second round (explicitly, so the comparison survives new defaults)
PREVIOUS = {"H": "H", "candidate_source": "velocities", "min_impulse_ratio": 0.0, "max_miss_distance_m": None,
            "closing_method": "impact_parameter", "model_sd_mps": 0.0, "pre_loss": "linear"}
VARIANTS: dict[str, dict[str, Any]] = {
    "previous default": PREVIOUS,
    "default (new)": {"H": "H"},
    "previous + head-anchored candidate table": {**PREVIOUS, "candidate_source": "head_savgol"},
    "previous + impulse closing": {**PREVIOUS, "closing_method": "impulse"},
    "default, no impulse-ratio / miss filter": {"H": "H", "min_impulse_ratio": 0.0, "max_miss_distance_m": None},
    "default, no H (box bottoms)": {},
    "default with a least-squares pre-impact line": {"H": "H", "pre_loss": "linear"},
    "round-3 default": {"H": "H", "interpolated_rows": "all", "boards_stop_candidates": False},
    "default with pair stop candidates": {"H": "H", "stop_candidates": True},
    "default without boards stop candidates": {"H": "H", "boards_stop_candidates": False},
    "default with refine up to 20 frames": {"H": "H", "refine_max_frames": 20},
    "default with a forward CA Kalman pre-impact": {"H": "H", "pre_method": "forward"},
    "default with interpolated rows in the fits": {"H": "H", "interpolated_rows": "all"},
    "default with refine up to 20 frames and no boards stop candidates": {"H": "H", "refine_max_frames": 20,
                                                                           "boards_stop_candidates": False},
    "default with refine up to 15 frames": {"H": "H", "refine_max_frames": 15},
    # round 5: the round-4 defaults, and the options not taken
    "round-4 default": {"H": "H", "contact_frame": "carry"},
    "round-4 default with the boards miss gate": {"H": "H", "contact_frame": "carry", "max_boards_miss_m": 0.4},
    "default with the boards miss gate": {"H": "H", "max_boards_miss_m": 0.4},
    "default with the closest contact frame": {"H": "H", "contact_frame": "closest"},
    "default with the later contact frame for boards too": {"H": "H", "contact_frame": "later"},
    "default with a 1 m/s closing gate": {"H": "H", "min_candidate_closing_mps": 1.0},
    "default with a 1.5 m/s closing gate": {"H": "H", "min_candidate_closing_mps": 1.5},
    "default with a 2-frame reach": {"H": "H", "contact_reach_frames": 2.0},
    "default with a 1-frame reach": {"H": "H", "contact_reach_frames": 1.0},
    # round 6: the tracks' own foot points (a contact-point detector, or the oracle's through
    # truth_contact_source), and the pre-impact fit / window / closing-model decomposition
    # (the tuning runs were made with position_bias_m 0.4 for every foot point: the rows below say so)
    "default with tracker foot points": {"H": "H", "foot_point": "tracker"},  # position_bias_m None → 0.1
    "default with contact foot points": {"H": "H", "foot_point": "contact"},  # detector rows; boxes elsewhere
    "round-5 default (box positions)": {"H": "H", "foot_point": "boxes"},  # the default before round 6 (lead)
    "contact foot points: position bias 0.2": {"H": "H", "foot_point": "contact", "position_bias_m": 0.2},
    "contact foot points: position bias 0.4": {"H": "H", "foot_point": "contact", "position_bias_m": 0.4},
    "contact foot points: window 15": {"H": "H", "foot_point": "contact", "pre_window_frames": 15},
    "contact foot points: forward CA Kalman": {"H": "H", "foot_point": "contact", "pre_method": "forward"},
    "tracker foot points: position bias 0.4": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.4},
    "tracker foot points: window 10": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.4, "pre_window_frames": 10},
    "tracker foot points: window 15": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.4, "pre_window_frames": 15},
    "tracker foot points: window 30": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.4, "pre_window_frames": 30},
    "tracker foot points: parabola": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.4, "pre_order": 2},
    "tracker foot points: least squares": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.4, "pre_loss": "linear"},
    "tracker foot points: forward CA Kalman": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.4, "pre_method": "forward"},
    "tracker foot points: impact-parameter closing": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.4,
                                                       "closing_method": "impact_parameter"},
    "tracker foot points: line-of-centres closing": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.4, "closing_method": "positions"},
    "tracker foot points: no position bias": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.0},
    "tracker foot points: position bias 0.1": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.1},
    "tracker foot points: position bias 0.2": {"H": "H", "foot_point": "tracker", "position_bias_m": 0.2},
    "default: miss distance 1.0": {"H": "H", "max_miss_distance_m": 1.0},
    "default: miss distance 1.2": {"H": "H", "max_miss_distance_m": 1.2},
    "default: impulse ratio 0.6": {"H": "H", "min_impulse_ratio": 0.6},
    "default: impulse ratio 0.7": {"H": "H", "min_impulse_ratio": 0.7},
    "default: contact distance 1.1": {"H": "H", "contact_distance_m": 1.1},
    "default: candidate window 9": {"H": "H", "candidate_window_frames": 9},
    "default: candidate window 11": {"H": "H", "candidate_window_frames": 11},
    "default: miss 1.2 + candidate window 11": {"H": "H", "max_miss_distance_m": 1.2, "candidate_window_frames": 11},
    "default: position bias 0.2": {"H": "H", "position_bias_m": 0.2},
    "default: position bias 0.0": {"H": "H", "position_bias_m": 0.0},
    "default: forward CA Kalman + position bias 0.2": {"H": "H", "pre_method": "forward", "position_bias_m": 0.2},
    "tracker foot points: forward CA Kalman + position bias 0.1": {"H": "H", "foot_point": "tracker",
                                                                    "pre_method": "forward", "position_bias_m": 0.1},
    "tracker foot points: forward CA Kalman + no position bias": {"H": "H", "foot_point": "tracker",
                                                                   "pre_method": "forward", "position_bias_m": 0.0},
    "tracker foot points: forward CA Kalman + line-of-centres": {"H": "H", "foot_point": "tracker",
                                                                  "pre_method": "forward", "closing_method": "positions"},
    "tracker foot points: window 10 + position bias 0.1": {"H": "H", "foot_point": "tracker",
                                                            "pre_window_frames": 10, "position_bias_m": 0.1},
    "tracker foot points: window 10 + line-of-centres": {"H": "H", "foot_point": "tracker", "pre_window_frames": 10,
                                                          "closing_method": "positions"},
    "tracker foot points: window 15 + line-of-centres": {"H": "H", "foot_point": "tracker", "pre_window_frames": 15,
                                                          "closing_method": "positions"},
    "default: window 10": {"H": "H", "pre_window_frames": 10},
    "default: window 15": {"H": "H", "pre_window_frames": 15},
    "default: window 30": {"H": "H", "pre_window_frames": 30},
    "default: parabola": {"H": "H", "pre_order": 2},
    "default: forward CA Kalman": {"H": "H", "pre_method": "forward"},
    "default: line-of-centres closing": {"H": "H", "closing_method": "positions"},
    # round 7 (session 6): end-trimmed pre-impact fits, the closing model's knobs with contact points
    "r7: boards trim 3": {"H": "H", "boards_trim_sigma": 3.0},
    "r7: boards trim 4": {"H": "H", "boards_trim_sigma": 4.0},
    "r7: boards trim 6": {"H": "H", "boards_trim_sigma": 6.0},
    "r7: pairs trim 4": {"H": "H", "pairs_trim_sigma": 4.0},
    "r7: impulse noise 2": {"H": "H", "impulse_noise_mps": 2.0},
    "r7: impulse noise 8": {"H": "H", "impulse_noise_mps": 8.0},
    "r7: contact radius 0.5": {"H": "H", "contact_radius_m": 0.5},
    "r7: contact radius 0.7": {"H": "H", "contact_radius_m": 0.7},
    "r7: position bias 0": {"H": "H", "position_bias_m": 0.0},
    "r7: boards stop reach 15": {"H": "H", "boards_stop_reach_frames": 15},
    "r7: boards stop reach 20": {"H": "H", "boards_stop_reach_frames": 20},
    "r7: boards stop reach 30": {"H": "H", "boards_stop_reach_frames": 30},
    "r7: boards trim 4 + stop reach 20": {"H": "H", "boards_trim_sigma": 4.0, "boards_stop_reach_frames": 20},
    "r7: impact parameter 6 frames": {"H": "H", "impact_parameter_frames": 6},
    "r7: impact parameter 10 frames": {"H": "H", "impact_parameter_frames": 10},
    "r7: impact parameter 14 frames": {"H": "H", "impact_parameter_frames": 14},
    "r7: impact parameter 40 frames": {"H": "H", "impact_parameter_frames": 40},
    "r7: impact parameter 30 frames": {"H": "H", "impact_parameter_frames": 30},
    "r7: impact parameter 50 frames": {"H": "H", "impact_parameter_frames": 50},
    "r7: impact parameter 61 frames": {"H": "H", "impact_parameter_frames": 61},
    "r7: trim 4 + refine 15": {"H": "H", "boards_trim_sigma": 4.0, "refine_max_frames": 15},
    "r7: trim 4 + refine 20": {"H": "H", "boards_trim_sigma": 4.0, "refine_max_frames": 20},
    "r7: trim 4 + ip 50": {"H": "H", "boards_trim_sigma": 4.0, "impact_parameter_frames": 50},
    "r7: trim 4 + ip 40": {"H": "H", "boards_trim_sigma": 4.0, "impact_parameter_frames": 40},
    "r7: trim 4 + refine 20 + ip 50": R7,
    # the held-out comparison (explicit values, so the rows keep their meaning whatever the defaults)
    "r7 old defaults (round 6)": {"H": "H", "boards_trim_sigma": None, "refine_max_frames": 10,
                                  "impact_parameter_frames": None},
    "r7 new (trim 4 + refine 20 + ip 50)": {**R7},
    "r7 + impulse ratio 1.0": {**R7, "min_impulse_ratio": 1.0},
    "r7 + impulse ratio 0.9": {**R7, "min_impulse_ratio": 0.9},
    "r7 + miss distance 0.7": {**R7, "max_miss_distance_m": 0.7},
    "r7 + 1 m/s closing gate": {**R7, "min_candidate_closing_mps": 1.0},
    "r7 + refine 25": {**R7, "refine_max_frames": 25},
    "r7 + ip 40": {**R7, "impact_parameter_frames": 40},
    "r7b: median impact parameter": {"H": "H", "impact_parameter_stat": "median"},
    "r7b: jumps 1 m": {"H": "H", "jump_m": 1.0},
    "r7b: jumps 0.6 m": {"H": "H", "jump_m": 0.6},
    "r7b: median + jumps 1 m": {"H": "H", "impact_parameter_stat": "median", "jump_m": 1.0},
    "r7b: median + jumps 1 m + boards trim 4": {"H": "H", "impact_parameter_stat": "median", "jump_m": 1.0,
                                                "boards_trim_sigma": 4.0},
    "r7b: median impact parameter over 50 frames": {"H": "H", "impact_parameter_stat": "median",
                                                    "impact_parameter_frames": 50},
    "r7b: median impact parameter over 10 frames": {"H": "H", "impact_parameter_stat": "median",
                                                    "impact_parameter_frames": 10},
    # round 8 (session 7): tuned on the pool of every seed looked at before (--pool)
    "r8 old defaults (round 7)": {"H": "H", "merge_candidates": False, "stop_candidates": False,
                                  "pre_inlier_m": None, "spike_m": None, "jump_m": None,
                                  "impact_parameter_stat": "mean", "impact_parameter_frames": None,
                                  "refine_max_frames": 10, "boards_trim_sigma": None},
    "r8 new (merge + brake 1.0 + impulse gate 2 + median + spread CI)": {**R8},
    "r8 new with brake 0.8": {**R8, "max_brake_ratio": 0.8},
    "r8 new with brake 1.2": {**R8, "max_brake_ratio": 1.2},
    "r8 new without brake gate": {**R8, "max_brake_ratio": None},
    "r8: merge candidates": {"H": "H", "merge_candidates": True},
    "r8: merge candidates reach 5": {"H": "H", "merge_candidates": True, "merge_reach_frames": 5},
    "r8: merge candidates reach 15": {"H": "H", "merge_candidates": True, "merge_reach_frames": 15},
    "r8: stop candidates": {"H": "H", "stop_candidates": True},
    "r8: inliers 0.3 m": {"H": "H", "pre_inlier_m": 0.3},
    "r8: inliers 0.5 m": {"H": "H", "pre_inlier_m": 0.5},
    "r8: inliers 0.8 m": {"H": "H", "pre_inlier_m": 0.8},
    "r8: spikes 1 m": {"H": "H", "spike_m": 1.0},
    "r8: median impact parameter": {"H": "H", "impact_parameter_stat": "median"},
    "r8: impulse gate 2": {"H": "H", "impulse_max_ratio": 2.0},
    "r8: impulse gate 1.5": {"H": "H", "impulse_max_ratio": 1.5},
    "r8: impulse gate 2 + spikes 1 m": {"H": "H", "impulse_max_ratio": 2.0, "spike_m": 1.0},
    "r8: impulse gate 2 + median": {"H": "H", "impulse_max_ratio": 2.0, "impact_parameter_stat": "median"},
    "r8: impulse gate 2 + inliers 0.5 m": {"H": "H", "impulse_max_ratio": 2.0, "pre_inlier_m": 0.5},
    "r8: impulse gate 2 + spikes 1 m + median": {"H": "H", "impulse_max_ratio": 2.0, "spike_m": 1.0,
                                                 "impact_parameter_stat": "median"},
    "r8: impulse gate 3 + median": {"H": "H", "impulse_max_ratio": 3.0, "impact_parameter_stat": "median"},
    "r8: impulse gate 2 + median + inliers 0.5 m": {"H": "H", "impulse_max_ratio": 2.0,
                                                    "impact_parameter_stat": "median", "pre_inlier_m": 0.5},
    "r8: spread CI": {"H": "H", "spread_ci": True},
    "r8: impulse gate 2 + median + spread CI": {"H": "H", "impulse_max_ratio": 2.0, "impact_parameter_stat": "median",
                                                "spread_ci": True},
    "r8: merge + brake 1.0": {"H": "H", "merge_candidates": True, "max_brake_ratio": 1.0},
    "r8: merge + brake 1.5": {"H": "H", "merge_candidates": True, "max_brake_ratio": 1.5},
    "r8: merge + brake 2.0": {"H": "H", "merge_candidates": True, "max_brake_ratio": 2.0},
    "r8: brake 1.0": {"H": "H", "max_brake_ratio": 1.0},
    # round 9 (session 8): the second-stage candidate scorer (benchmarks/impacts_scorer.py trains it)
    "r9: loose generation (no scorer)": {"H": "H", **R9_LOOSE},
    "r9: scorer": {"H": "H", "scorer": str(R9_SCORER)},
    "r9: scorer + earliest repeat kept": {"H": "H", "scorer": str(R9_SCORER), "scorer_dedupe": "frame"},
    "r9: scorer at 0.58 (CV best F1)": {"H": "H", "scorer": str(R9_SCORER), "scorer_threshold": 0.58},
    # round 11 (session 10): the v2 scorer (contact-break evidence), trained on truth-box + pixel sets
    "r11: scorer v2": {"H": "H", "scorer": str(R11_SCORER)},
    "r11: scorer v2 at 0.48": {"H": "H", "scorer": str(R11_SCORER), "scorer_threshold": 0.48},
    "r11: shipped scorer at 0.32": {"H": "H", "scorer": str(R9_SCORER), "scorer_threshold": 0.32},
    # boards candidates are carried to 0.3 m from the boards and come out late (offsets 0…+9 frames)
    "r11: boards contact 0.6": {"H": "H", "boards_contact_m": 0.6},
    "r11: boards contact 0.8": {"H": "H", "boards_contact_m": 0.8},
    "r11: scorer + boards contact 0.6": {"H": "H", "scorer": str(R9_SCORER), "boards_contact_m": 0.6},
    "r11: scorer v2 + boards contact 0.6": {"H": "H", "scorer": str(R11_SCORER), "boards_contact_m": 0.6},
    "r11: scorer v2 + boards contact 0.8": {"H": "H", "scorer": str(R11_SCORER), "boards_contact_m": 0.8},
    # round 12 (session 11): closing velocity from pixels (R12_CLOSING); the occlusion mask and the priors not taken
    "r12: occlusion mask 0.1": {"H": "H", "fit_occlusion_iou": 0.1},
    "r12: occlusion mask 0.2": {"H": "H", "fit_occlusion_iou": 0.2},
    "r12: posterior geometry": {"H": "H", "closing_geometry": "posterior"},
    "r12: posterior geometry, prior 0.5": {"H": "H", "closing_geometry": "posterior", "closing_prior_sd": 0.5},
    "r12: inliers 0.5": {"H": "H", "pre_inlier_m": 0.5},
    "r12: closing (inliers 0.5 + posterior)": {"H": "H", **R12_CLOSING},
    "r12: closing, candidates too": {"H": "H", **R12_CLOSING, "candidate_closing": True},
    "r12: scorer + closing, candidates too": {"H": "H", "scorer": str(R9_SCORER), **R12_CLOSING,
                                              "candidate_closing": True},
    "r12: closing with prior 0.5": {"H": "H", **R12_CLOSING, "closing_prior_sd": 0.5},
    "r12: scorer + closing": {"H": "H", "scorer": str(R9_SCORER), **R12_CLOSING},
    "r12: scorer + posterior": {"H": "H", "scorer": str(R9_SCORER), "closing_geometry": "posterior",
                                "candidate_closing": False},
    # round 13b (session 12): the operating point with the 0.9.0 tracker — the shipped scorer at another
    # threshold, and the hand rules gated by the shipped scorer's probability (R13_GATE, benchmark only)
    "r13: scorer at 0.34": {"H": "H", "scorer": str(R9_SCORER), "scorer_threshold": 0.34},
    "r13: rules gated by scorer 0.10": {"H": "H", R13_GATE: {"scorer": str(R9_SCORER), "min_probability": 0.10}},
    "r13: rules gated by scorer 0.06": {"H": "H", R13_GATE: {"scorer": str(R9_SCORER), "min_probability": 0.06}},
    # round 14 (session 13): closing velocity — the impulse direction's weight and post window (R14_CLOSING)
    "r14: impulse closing": {"H": "H", **R14_CLOSING},
    "r14: scorer + impulse closing": {"H": "H", "scorer": str(R9_SCORER), **R14_CLOSING},
    "r14: impulse noise 2": {"H": "H", "closing_impulse_noise_mps": 2.0, "candidate_closing": False},
    "r14: impulse gap 0": {"H": "H", "closing_impulse_gap_frames": 0, "candidate_closing": False},
    "r14: impulse gap 0 + noise 3": {"H": "H", "closing_impulse_noise_mps": 3.0, "closing_impulse_gap_frames": 0,
                                     "candidate_closing": False},
    "r14: impulse gap 1 + noise 2": {"H": "H", "closing_impulse_noise_mps": 2.0, "closing_impulse_gap_frames": 1,
                                     "candidate_closing": False},
    "r14: impulse closing, candidates too": {"H": "H", **R14_CLOSING, "candidate_closing": True},
    # issue 6 round 14d: a boards candidate's carry-forward to the boards capped (ImpactConfig.boards_refine_frames)
    **{f"r14d: boards refine {n}": {"H": "H", "boards_refine_frames": n} for n in (4, 6, 8)},
    **{f"r14d: scorer + boards refine {n}": {"H": "H", "scorer": str(R9_SCORER), "boards_refine_frames": n}
       for n in (6, 8, 10, 12)},
    "r14d: scorer at 0.30": {"H": "H", "scorer": str(R9_SCORER), "scorer_threshold": 0.30},
    **{f"r14d: scorer + boards refine {n} at {t:.2f}": {"H": "H", "scorer": str(R9_SCORER), "boards_refine_frames": n,
                                                        "scorer_threshold": t} for n in (8, 10) for t in (0.30, 0.34)},
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=parse_seeds, default=parse_seeds("9101-9116"))
    ap.add_argument("--cameras", type=lambda s: s.split(","), default=["fixed", "panning"])
    ap.add_argument("--cache", type=Path, default=ROOT / "data" / "bench" / "velocity")
    ap.add_argument("--prep", type=Path, default=ROOT / "data" / "bench" / "impacts" / "prep")
    ap.add_argument("--source", default="truth-boxes",
                    help="truth-boxes | module:function (e.g. benchmarks.velocity_pipeline:pipeline_source)")
    ap.add_argument("--video", action="store_true", help="render the mp4 too (pixel sources need it)")
    ap.add_argument("--variants", type=lambda s: s.split(","), default=None, help="names of VARIANTS to run")
    ap.add_argument("--tol", type=int, default=6, help="candidate ↔ truth contact frame tolerance")
    ap.add_argument("--cache-tag", default=None,
                    help="prepared clips of this retracking-code hash (e.g. 5c610dbe = round 4's tracker)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--no-closing", action="store_true", help="candidates only")
    ap.add_argument("--no-candidates", action="store_true", help="closing velocities of the upstream events only")
    ap.add_argument("--sweep", type=Path, default=None, help="sweep min_impulse_ratio, write the PR curve PNG here")
    ap.add_argument("--diagnose", type=Path, default=None,
                    help="write one row per scripted impact (what the chain saw before contact) to this CSV, "
                         "for the first variant")
    ap.add_argument("--diagnose-selection", type=Path, default=None,
                    help="write one row per scripted impact with the candidate stage that lost it (rules, pipeline "
                         "scorer, loose / wide generation; round 11) to this CSV and print the cause table")
    ap.add_argument("--outliers", type=Path, default=None,
                    help="write the closing error of every scripted impact with its causes (lag, noise, geometry) "
                         "to this CSV, for the first variant")
    ap.add_argument("--rows", type=Path, default=None,
                    help="write each variant's closing rows and candidate rows as CSV into this folder")
    ap.add_argument("--pool", action="store_true",
                    help="run the round-8 tuning pool (POOL_SETS: every seed looked at before, each set with its "
                         "own rendered clips and chain cache) instead of --seeds / --cache; prints each set and the pool")
    ap.add_argument("--sets", default=None,
                    help="SEEDS@CACHE@CHAIN;… clip sets (as --pool, other sets): SEEDS as --seeds, CACHE the rendered "
                         "clips, CHAIN the RINKFLOW_CHAIN_CACHE of that set")
    args = ap.parse_args(argv)
    t0 = time.time()
    import os

    spec = args.sets if args.sets is not None else (POOL_SETS if args.pool else None)
    sets = parse_sets(spec) if spec is not None else [("", args.seeds, args.cache, os.environ.get(
        "RINKFLOW_CHAIN_CACHE", ""))]
    clip_sets: dict[str, tuple[list[dict[str, Any]], Path, str]] = {}
    for label, seeds, cache, chain in sets:
        if chain:
            os.environ["RINKFLOW_CHAIN_CACHE"] = chain
        clip_sets[label] = ([prepare(s, cam, cache, args.prep, source=args.source, video=args.video,
                                     cache_tag=args.cache_tag) for s in seeds for cam in args.cameras], cache, chain)
    print(f"{sum(len(c) for c, _, _ in clip_sets.values())} clips prepared in {time.time() - t0:.0f} s", flush=True)
    variants = VARIANTS if args.variants is None else {k: VARIANTS[k] for k in args.variants}
    if args.diagnose:
        parts = []
        for clips, cache, chain in clip_sets.values():
            if chain:
                os.environ["RINKFLOW_CHAIN_CACHE"] = chain
            parts.append(diagnose(clips, next(iter(variants.values())), cache, tol=args.tol))
        diag = pd.concat(parts, ignore_index=True)
        args.diagnose.parent.mkdir(parents=True, exist_ok=True)
        diag.to_csv(args.diagnose, index=False)
        print(f"diagnosis: {len(diag)} scripted impacts, {int(diag['found'].sum())} found -> {args.diagnose}")
    if args.diagnose_selection:
        diag = pd.concat([diagnose_selection(clips, tol=args.tol) for clips, _, _ in clip_sets.values()],
                         ignore_index=True)
        args.diagnose_selection.parent.mkdir(parents=True, exist_ok=True)
        diag.to_csv(args.diagnose_selection, index=False)
        table = pd.DataFrame({c: diag[f"cause_{c}"].value_counts() for c in ("rules", "scorer")}).fillna(0).astype(int)
        print(f"selection diagnosis: {len(diag)} scripted, {int(diag['in_view'].sum())} in view -> "
              f"{args.diagnose_selection}\n{table.to_string()}", flush=True)
    if args.outliers:
        out = pd.concat([closing_outliers(clips, next(iter(variants.values()))) for clips, _, _ in clip_sets.values()],
                        ignore_index=True)
        out = out.reindex(out["err"].abs().sort_values(ascending=False).index) if len(out) else out
        args.outliers.parent.mkdir(parents=True, exist_ok=True)
        out.to_csv(args.outliers, index=False)
        print(f"closing outliers: {len(out)} scripted impacts -> {args.outliers}")
    per_set = {label: evaluate(clips, variants, tol=args.tol, closing=not args.no_closing,
                               cands=not args.no_candidates) for label, (clips, _, _) in clip_sets.items()}
    if len(per_set) > 1:
        for label, r in per_set.items():
            print(f"== set {label}", flush=True)
            print_results(r)
        print("== pool", flush=True)
        res = pool_results(per_set)
    else:
        res = next(iter(per_set.values()))
    print_results(res)
    print("| variant | set | p–p MAE (n; median / p90) | boards MAE (n; median / p90) | CI95 cover p–p / boards "
          "| recall (found; in view; observable) | precision |")
    for name in res:
        for label, r in per_set.items():
            print(table_rows(name, label or "all", r[name]))
        if len(per_set) > 1:
            print(table_rows(name, "**pool**", res[name]))
    if args.sweep:
        curves = {}
        for name, out in res.items():
            if "candidates" in out and len(out["cand_rows"]):
                curves[name] = sweep_impulse_ratio(out["cand_rows"], out["candidates"]["n_scripted"])
                print(f"-- impulse-ratio sweep [{name}]\n{curves[name].round(3).to_string(index=False)}")
        if curves:
            args.sweep.parent.mkdir(parents=True, exist_ok=True)
            plot_pr(curves, args.sweep)
    if args.rows:
        args.rows.mkdir(parents=True, exist_ok=True)
        for i, (name, out) in enumerate(res.items()):
            for kind in ("closing_rows", "cand_rows"):
                if len(out[kind]):
                    out[kind].assign(variant=name).to_csv(args.rows / f"v{i}_{kind}.csv", index=False)
    if args.json:
        def strip(r: dict[str, Any]) -> dict[str, Any]:
            return {k: {kk: vv for kk, vv in v.items() if not kk.endswith("_rows")} for k, v in r.items()}

        blob = strip(res) if len(per_set) == 1 else {"pool": strip(res), **{k: strip(v) for k, v in per_set.items()}}
        args.json.write_text(json.dumps(blob, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
