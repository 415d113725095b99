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

Tune on seeds 9101–9116, report on the held-out seeds 9201–9212:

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

from benchmarks.velocity import ensure_clip, run_estimators, truth_boxes_source  # noqa: E402
from tasks.impacts import find_impacts  # noqa: E402
from tasks.rink import RinkTemplate  # noqa: E402
from tasks.synth.config import ClipConfig  # noqa: E402
from tasks.synth.truth import load_truth  # noqa: E402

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
    seen = {tid: g.to_numpy() for tid, g in tracks.groupby("track_id")["frame"]}
    out = []
    for r in timp.itertuples():
        ok = True
        for tid in (r.object_a, r.object_b):
            if tid < 0:
                continue
            f = seen.get(int(tid), np.zeros(0, dtype=np.int64))
            ok &= int(((f >= r.frame - window) & (f <= r.frame)).sum()) >= need
        out.append(bool(ok))
    return out


def upstream_events(clip: str, scripted: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({
        "event_id": [f"t{i}" for i in range(len(scripted))], "game_id": clip,
        "frame": scripted["frame"].to_numpy(), "player_a_track_id": scripted["object_a"].to_numpy(),
        "player_b_track_id": [None if b < 0 else int(b) for b in scripted["object_b"]],
        "contact_type": ["shoulder" if b >= 0 else "boards" for b in scripted["object_b"]],
    })


def evaluate(clips: list[dict[str, Any]], variants: dict[str, dict[str, Any]], tol: int = 6,
             closing: bool = True, cands: bool = True,
             transform: Callable[[pd.DataFrame], pd.DataFrame] | None = None) -> dict[str, Any]:
    """Closing-velocity errors and candidate recall / precision of each find_impacts variant."""
    res: dict[str, Any] = {}
    for name, kw in variants.items():
        rows: list[dict[str, Any]] = []
        tp = nc = found = n_scr = n_obs = found_obs = 0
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
                                      on_unmatched="drop", **kw2)
                j = imp.merge(scripted.assign(upstream_event_id=ev["event_id"].to_numpy()),
                              on="upstream_event_id", suffixes=("", "_true"))
                for r in j.itertuples():
                    rows.append({"clip": c["clip"], "kind": r.kind, "frame": r.frame, "a": r.object_a,
                                 "b": r.object_b, "true": r.closing_velocity_mps_true, "est": r.closing_velocity_mps,
                                 "ci95": r.closing_velocity_ci95_mps})
            if cands:
                cand, _ = find_impacts(c["tracks"], c["vel"], FPS, rink, None, game_id=c["clip"], **kw2)
                m = match_candidates(cand, timp, tol)
                tp += sum(m["c_hit"])
                nc += len(cand)
                found += sum(f for f, s in zip(m["t_found"], m["t_scripted"], strict=True) if s)
                n_scr += sum(m["t_scripted"])
                obs = observable(c["tracks"], timp)
                n_obs += sum(o for o, sc in zip(obs, m["t_scripted"], strict=True) if sc)
                found_obs += sum(f for f, o, sc in zip(m["t_found"], obs, m["t_scripted"], strict=True) if sc and o)
                ratio = cand.attrs.get("impulse_ratio", {})
                cand_rows.append(cand.assign(clip=c["clip"], hit=m["c_hit"],
                                             impulse_ratio=[ratio.get(i, np.nan) for i in cand["impact_id"]]))
                # which scripted truth impacts each candidate finds (for threshold sweeps)
                tk = [(_key(r.object_a, r.object_b), int(r.frame)) for r in timp.itertuples()]
                finds = [[j for j, (t, tf) in enumerate(tk) if timp["scripted"].iloc[j] and t == _key(r.track_a, r.track_b)
                          and abs(int(r.frame) - tf) <= tol] for r in cand.itertuples()]
                cand_rows[-1]["finds"] = [[f"{c['clip']}:{j}" for j in fl] for fl in finds]
        cr = pd.DataFrame(rows)
        out: dict[str, Any] = {"seconds": time.perf_counter() - t0}
        if len(cr):
            cr["err"] = cr["est"] - cr["true"]
            for kind, g in [("all", cr), *cr.groupby("kind")]:
                e = g["err"].abs()
                out[f"closing_{kind}"] = {"n": len(g), "mae": float(e.mean()), "median": float(e.median()),
                                          "p90": float(e.quantile(0.9)), "bias": float(g["err"].mean()),
                                          "within_0.3": float((e <= 0.3).mean()),
                                          "ci95_cover": float((e <= g["ci95"]).mean())}
        if cands:
            out["candidates"] = {"recall": found / max(n_scr, 1), "found": found, "n_scripted": n_scr,
                                 "recall_observable": found_obs / max(n_obs, 1), "found_observable": found_obs,
                                 "n_observable": n_obs,
                                 "precision": tp / max(nc, 1), "tp": tp, "n_cand": nc}
        out["closing_rows"] = cr
        out["cand_rows"] = pd.concat(cand_rows, ignore_index=True) if cand_rows else pd.DataFrame()
        res[name] = out
    return res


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
                         f"{c['recall_observable']:.2f} = {c['found_observable']}/{c['n_observable']}) "
                         f"precision {c['precision']:.2f} ({c['tp']}/{c['n_cand']})")
        parts.append(f"[{out['seconds']:.0f} s]")
        print(" | ".join(parts), flush=True)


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
    ap.add_argument("--sweep", type=Path, default=None, help="sweep min_impulse_ratio, write the PR curve PNG here")
    args = ap.parse_args(argv)
    t0 = time.time()
    clips = [prepare(s, cam, args.cache, args.prep, source=args.source, video=args.video, cache_tag=args.cache_tag)
             for s in args.seeds for cam in args.cameras]
    print(f"{len(clips)} clips prepared in {time.time() - t0:.0f} s", flush=True)
    variants = VARIANTS if args.variants is None else {k: VARIANTS[k] for k in args.variants}
    res = evaluate(clips, variants, tol=args.tol, closing=not args.no_closing)
    print_results(res)
    if args.sweep:
        curves = {}
        for name, out in res.items():
            if "candidates" in out and len(out["cand_rows"]):
                curves[name] = sweep_impulse_ratio(out["cand_rows"], out["candidates"]["n_scripted"])
                print(f"-- impulse-ratio sweep [{name}]\n{curves[name].round(3).to_string(index=False)}")
        if curves:
            args.sweep.parent.mkdir(parents=True, exist_ok=True)
            plot_pr(curves, args.sweep)
    if args.json:
        args.json.write_text(json.dumps(
            {k: {kk: vv for kk, vv in v.items() if not kk.endswith("_rows")} for k, v in res.items()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
