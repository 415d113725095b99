"""Issue 6 round 9: train and cross-validate the second-stage candidate scorer.

Candidates come from :func:`tasks.impacts.find_impacts` run with a recall-oriented
generation config (:data:`GENERATIONS`; no scorer), with their features
(``impacts_df.attrs['candidate_features']``, before de-duplication). A candidate's label is
1 when it matches a truth impact of the clip (same pair — boards: same player — and contact
frame within ``--tol`` frames; :func:`benchmarks.impacts.match_candidates`, the benchmark's
precision rule). The scorer (:class:`tasks.impacts.scorer.ImpactScorer`, L2 logistic
regression) is cross-validated leave-one-set-out (the folds are the clip sets: no clip, and no
seed seen by two detectors, is ever in train and test); each threshold's candidates are
de-duplicated as find_impacts does (:func:`tasks.impacts.core.dedupe_impacts`) and scored
like ``benchmarks/impacts.py`` (recall all / in view / observable over scripted impacts,
precision over all candidates). The operating point is the threshold of the pooled
out-of-fold curve with the largest recall at precision ≥ ``--min-precision``; the model
fitted on the whole pool with that threshold is written to ``--out``.

    .venv/bin/python benchmarks/impacts_scorer.py --prep data/bench/impacts_r9/prep --cache-tag a67112b5 \\
        --out data/bench/impacts_r9/impact_scorer.json --figure docs/benchmarks/impacts_r9_scorer_pr.png
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.impacts import (  # noqa: E402
    FPS,
    POOL_SETS,
    R9_LOOSE,
    evaluate,
    in_view,
    match_candidates,
    observable,
    parse_sets,
    prepare,
)
from tasks.impacts import ImpactConfig, candidate_features, find_impacts  # noqa: E402
from tasks.impacts.core import dedupe_impacts  # noqa: E402
from tasks.impacts.scorer import FEATURES, FEATURES_V2, ImpactScorer, feature_matrix  # noqa: E402
from tasks.rink import RinkTemplate  # noqa: E402

#: the round-9 pool: round 8's four sets plus 9601–9606 on the current default detector
R9_POOL = POOL_SETS + ";9601-9606@data/bench/impacts/video@data/bench/velocity/chain_r8"

#: recall-oriented candidate generation (ImpactConfig overrides; the hand gates off)
LOOSE = {"min_impulse_ratio": 0.0, "max_miss_distance_m": None, "max_brake_ratio": None}
GENERATIONS: dict[str, dict[str, Any]] = {
    "default gates": {},
    "gates off": {**LOOSE},
    "gates off + stop": {**LOOSE, "stop_candidates": True},
    "loose": {**R9_LOOSE},
    "loose + 1.2 m": {**LOOSE, "stop_candidates": True, "refine_max_frames": 20, "boards_stop_reach_frames": 20,
                      "contact_distance_m": 1.2},
    "loose + 1.5 m": {**LOOSE, "stop_candidates": True, "refine_max_frames": 20, "boards_stop_reach_frames": 20,
                      "contact_distance_m": 1.5, "merge_reach_frames": 15},
}


def split_set_options(spec: str) -> tuple[str, dict[str, dict[str, str]]]:
    """Round 11: a set may carry its own source, retrack tag and prep folder,
    ``SEEDS@CACHE@CHAIN@SOURCE@TAG@PREP`` (empty fields: the command-line values), so that
    truth-box sets and pixel sets can be folds of one pool. Returns (the ``SEEDS@CACHE@CHAIN;…``
    spec, seeds label → {source, tag, prep} overrides)."""
    parts, extra = [], {}
    for part in spec.split(";"):
        if not part.strip():
            continue
        f = part.strip().split("@")
        parts.append("@".join(f[:3]))
        if len(f) > 3:
            extra[f[0]] = {k: v for k, v in zip(("source", "tag", "prep"), f[3:], strict=False) if v}
    return ";".join(parts), extra


def load_sets(spec: str, prep: Path, tag: str, source: str) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    spec, extra = split_set_options(spec)
    for label, seeds, cache, chain in parse_sets(spec):
        if chain:
            os.environ["RINKFLOW_CHAIN_CACHE"] = chain
        o = extra.get(label, {})
        src = o.get("source", source)
        out[label] = [prepare(s, cam, cache, Path(o.get("prep", prep)), source=src, video=src != "truth-boxes",
                              cache_tag=o.get("tag", tag)) for s in seeds for cam in ("fixed", "panning")]
    return out


#: the scorer's feature lists by name (``--features``; v2 = round 11's contact-break evidence)
FEATURE_LISTS: dict[str, tuple[str, ...]] = {"v1": FEATURES, "v2": FEATURES_V2}


def clip_candidates(c: dict[str, Any], gen: dict[str, Any], tol: int,
                    features: tuple[str, ...] = FEATURES) -> dict[str, Any]:
    """One clip's generated candidates (features, labels) and its truth (for scoring)."""
    rink = RinkTemplate.from_dict(c["rink"])
    imp, _ = find_impacts(c["tracks"], c["vel"], FPS, rink, None, game_id=c["clip"], H=c["H"], **gen)
    fe = candidate_features(imp)
    timp = c["impacts"]
    m = match_candidates(fe, timp, tol) if len(fe) else {"c_hit": []}
    fe["label"] = np.asarray(m["c_hit"], dtype=float)
    fe["closing_true"] = truth_closing(fe, timp, tol)
    return {"clip": c["clip"], "fe": fe, "X": feature_matrix(fe.to_dict("records"), features), "timp": timp,
            "view": in_view(c["objects"], timp), "obs": observable(c["tracks"], timp),
            "window": ImpactConfig(**{k: v for k, v in gen.items() if k in ImpactConfig.__dataclass_fields__})
            .dedupe_frames(FPS)}


def truth_closing(cand: pd.DataFrame, timp: pd.DataFrame, tol: int) -> list[float]:
    """Per candidate the oracle closing velocity of the truth impact it matches (same pair,
    nearest contact frame within ``tol``; NaN when none)."""
    tk = [(_pair(r.object_a, r.object_b), int(r.frame), float(r.closing_velocity_mps)) for r in timp.itertuples()]
    tc = []
    for r in cand.itertuples():
        k = _pair(r.track_a, r.track_b)
        best = [(abs(int(r.frame) - tf), cv) for t, tf, cv in tk if t == k and abs(int(r.frame) - tf) <= tol]
        tc.append(min(best)[1] if best else np.nan)
    return tc


def _pair(a: Any, b: Any) -> tuple[int, int]:
    a = int(a)
    b = -1 if b is None or pd.isna(b) else int(b)
    return (min(a, b), max(a, b)) if b >= 0 else (a, -1)


def _rows(fe: pd.DataFrame) -> list[dict[str, Any]]:
    rows = fe.to_dict("records")
    for r in rows:
        for k in ("track_b", "player_a", "player_b"):
            if r[k] is not None and not isinstance(r[k], str) and pd.isna(r[k]):
                r[k] = None
        if r["track_b"] is not None:
            r["track_b"] = int(r["track_b"])
        r["track_a"] = int(r["track_a"])
    return rows


def score_at(cc: list[dict[str, Any]], probs: list[np.ndarray], thr: float, tol: int,
             dedupe: str = "confidence") -> dict[str, Any]:
    """Candidates with probability ≥ thr, de-duplicated per clip (``dedupe``: keep the most
    probable or the earliest repeat, :class:`ImpactConfig` ``scorer_dedupe``), scored as
    benchmarks/impacts.py."""
    found = n_scr = fv = nv = fo = no = tp = nc = 0
    errs: list[float] = []
    for c, p in zip(cc, probs, strict=True):
        timp = c["timp"]
        keep = c["fe"][p >= thr].assign(confidence=p[p >= thr])
        rows = _rows(keep)
        if c["window"] is not None and dedupe != "none":
            rows, _ = dedupe_impacts(rows, c["window"], dedupe)
        kept = pd.DataFrame(rows, columns=keep.columns) if rows else keep.iloc[:0]
        m = match_candidates(kept, timp, tol)
        tp += sum(m["c_hit"])
        nc += len(kept)
        for f, s, v, o in zip(m["t_found"], m["t_scripted"], c["view"], c["obs"], strict=True):
            if s:
                n_scr += 1
                found += f
                nv += v
                fv += f and v
                no += o
                fo += f and o
        e = np.asarray(kept["closing_mps"].to_numpy(float) - kept["closing_true"].to_numpy(float), dtype=np.float64)
        errs.extend(e[np.isfinite(e)].tolist())
    prec = tp / max(nc, 1)
    rec = found / max(n_scr, 1)
    return {"threshold": thr, "recall": rec, "found": found, "n_scripted": n_scr, "recall_in_view": fv / max(nv, 1),
            "found_in_view": fv, "n_in_view": nv, "recall_observable": fo / max(no, 1), "precision": prec, "tp": tp,
            "n_cand": nc, "f1": 2 * prec * rec / max(prec + rec, 1e-9),
            "cand_closing_mae": float(np.mean(np.abs(errs))) if errs else float("nan"), "n_closing": len(errs)}


THRESHOLDS: list[float] = [0.0, *(round(0.02 * i, 3) for i in range(1, 50))]


def curve(cc: list[dict[str, Any]], probs: list[np.ndarray], tol: int, dedupe: str = "confidence") -> pd.DataFrame:
    return pd.DataFrame([score_at(cc, probs, float(t), tol, dedupe) for t in THRESHOLDS])


def operating_point(cv: pd.DataFrame, min_precision: float) -> tuple[pd.Series, pd.Series]:
    """(row with the largest recall at precision ≥ min_precision — ties: the lower threshold —,
    row with the best F1)."""
    ok = cv[cv["precision"] >= min_precision]
    op = ok.sort_values(["recall", "threshold"], ascending=[False, True]).iloc[0] if len(ok) else \
        cv.sort_values("precision", ascending=False).iloc[0]
    f1 = cv.sort_values(["f1", "threshold"], ascending=[False, True]).iloc[0]
    return op, f1


def cross_validate(per_set: dict[str, list[dict[str, Any]]], l2: float, tol: int,
                   dedupe: str = "confidence") -> dict[str, Any]:
    """Leave-one-set-out: out-of-fold probabilities per clip, per-fold and pooled curves."""
    labels = list(per_set)
    oof: dict[str, list[np.ndarray]] = {}
    coefs = []
    for held in labels:
        Xtr = np.concatenate([c["X"] for s in labels if s != held for c in per_set[s]])
        ytr = np.concatenate([c["fe"]["label"].to_numpy(float) for s in labels if s != held for c in per_set[s]])
        sc = ImpactScorer.fit(Xtr, ytr, l2=l2)
        coefs.append(sc.coef)
        oof[held] = [sc.proba(c["X"]) if len(c["X"]) else np.zeros(0) for c in per_set[held]]
    folds = {s: curve(per_set[s], oof[s], tol, dedupe) for s in labels}
    allc = [c for s in labels for c in per_set[s]]
    allp = [p for s in labels for p in oof[s]]
    return {"folds": folds, "pooled": curve(allc, allp, tol, dedupe), "oof": oof, "coef_sd": np.std(coefs, axis=0)}


def plot(cv: dict[str, Any], base: dict[str, dict[str, Any]], op: pd.Series, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
    for ax, col, name in ((axes[0], "recall", "recall (all scripted)"), (axes[1], "recall_in_view", "recall (in view)")):
        for i, (s, fc) in enumerate(cv["folds"].items()):
            fc = fc[fc["n_cand"] > 0]  # an empty set has no precision
            ax.plot(fc[col], fc["precision"], lw=0.8, alpha=0.7, color=f"C{i}", label=f"fold {s} (○ its default)")
            if s in base:
                ax.plot(base[s][col], base[s]["precision"], "o", ms=6, mfc="none", color=f"C{i}")
        pc = cv["pooled"][cv["pooled"]["n_cand"] > 0]
        ax.plot(pc[col], pc["precision"], "k-", lw=2, label="pooled (out of fold)")
        bp = base["pool"]
        ax.plot(bp[col], bp["precision"], "s", ms=9, color="C3", label="default ImpactConfig (pool)")
        ax.plot(op[col], op["precision"], "*", ms=14, color="k", label=f"chosen p ≥ {op['threshold']:.2f}")
        ax.axhline(0.70, color="0.6", ls=":", lw=1)
        ax.axvline(0.90, color="0.6", ls=":", lw=1)
        ax.set_xlabel(name)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("precision")
    axes[1].legend(fontsize=7, loc="lower left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def baseline(per_set_clips: dict[str, list[dict[str, Any]]], tol: int) -> dict[str, dict[str, Any]]:
    """Default ImpactConfig candidates per set and pooled (benchmarks/impacts.py:evaluate)."""
    out: dict[str, dict[str, Any]] = {}
    tot: dict[str, float] = {}
    for s, clips in per_set_clips.items():
        r = evaluate(clips, {"default": {"H": "H"}}, tol=tol, closing=False)["default"]
        c = r["candidates"]
        cr = r["cand_rows"]
        errs = []
        for clip in clips:
            g = cr[cr["clip"] == clip["clip"]]
            if len(g):
                e = g["closing_velocity_mps"].to_numpy(float) - np.asarray(truth_closing(g, clip["impacts"], tol))
                errs += e[np.isfinite(e)].tolist()
        tot["_err_sum"] = tot.get("_err_sum", 0.0) + float(np.abs(errs).sum())
        tot["_err_n"] = tot.get("_err_n", 0) + len(errs)
        out[s] = {**c, "cand_closing_mae": float(np.mean(np.abs(errs))) if errs else float("nan"),
                  "n_closing": len(errs)}
        for k in ("found", "n_scripted", "found_in_view", "n_in_view", "found_observable", "n_observable", "tp",
                  "n_cand"):
            tot[k] = tot.get(k, 0) + c[k]
        out[s]["_rows"] = cr
    tot["cand_closing_mae"] = tot.pop("_err_sum") / max(tot["_err_n"], 1)
    tot["n_closing"] = tot.pop("_err_n")
    out["pool"] = {"recall": tot["found"] / tot["n_scripted"], "recall_in_view": tot["found_in_view"] / tot["n_in_view"],
                   "recall_observable": tot["found_observable"] / tot["n_observable"],
                   "precision": tot["tp"] / tot["n_cand"], **tot}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", default=R9_POOL, help="SEEDS@CACHE@CHAIN;… (folds = sets)")
    ap.add_argument("--prep", type=Path, default=ROOT / "data/bench/impacts_r9/prep")
    ap.add_argument("--cache-tag", required=True, help="the prepared clips' retrack tag (pin it)")
    ap.add_argument("--source", default="benchmarks.velocity_pipeline:retrack_source")
    ap.add_argument("--generation", default="loose", help=f"one of {list(GENERATIONS)}, or several with ','")
    ap.add_argument("--l2", default="1.0", help="L2 penalty; several with ',' (the first writes --out / --figure)")
    ap.add_argument("--dedupe", default="confidence", choices=("confidence", "frame"),
                    help="which repeat of a contact the de-duplication keeps (ImpactConfig.scorer_dedupe)")
    ap.add_argument("--tol", type=int, default=6)
    ap.add_argument("--min-precision", type=float, default=0.70)
    ap.add_argument("--out", type=Path, default=None, help="write the whole-pool scorer JSON here")
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--csv", type=Path, default=None, help="folder for the curves and candidate tables")
    ap.add_argument("--candidates", type=Path, default=None,
                    help="folder caching each generation's candidates (pickle per generation and feature list; "
                         "delete it when the sets or the code change)")
    ap.add_argument("--features", default="v1", choices=tuple(FEATURE_LISTS),
                    help="feature list (v2: + the contact-break evidence of round 11)")
    args = ap.parse_args(argv)
    t0 = time.time()
    clips = load_sets(args.sets, args.prep, args.cache_tag, args.source)
    print(f"{sum(len(v) for v in clips.values())} clips in {time.time() - t0:.0f} s", flush=True)
    base = baseline(clips, args.tol)
    for s, b in base.items():
        print(f"default [{s}]: recall {b['recall']:.3f} ({b['found']}/{b['n_scripted']}), in view "
              f"{b['recall_in_view']:.3f}, observable {b['recall_observable']:.3f}, precision {b['precision']:.3f} "
              f"({b['tp']}/{b['n_cand']}), matched-candidate closing MAE {b['cand_closing_mae']:.3f} "
              f"(n {b['n_closing']})", flush=True)
    summary: dict[str, Any] = {"default": {s: {k: v for k, v in b.items() if not k.startswith("_")}
                                           for s, b in base.items()}}
    for gname in args.generation.split(","):
        gen = GENERATIONS[gname]
        t1 = time.process_time()
        cached = args.candidates / f"{gname.replace(' ', '_')}_{args.features}.pkl" if args.candidates else None
        if cached is not None and cached.exists():
            with cached.open("rb") as fh:
                per_set = pickle.load(fh)
        else:
            per_set = {s: [clip_candidates(c, gen, args.tol, FEATURE_LISTS[args.features]) for c in cl]
                       for s, cl in clips.items()}
            if cached is not None:
                cached.parent.mkdir(parents=True, exist_ok=True)
                with cached.open("wb") as fh:
                    pickle.dump(per_set, fh)
        n = sum(len(c["fe"]) for v in per_set.values() for c in v)
        pos = sum(int(c["fe"]["label"].sum()) for v in per_set.values() for c in v)
        allc = [c for v in per_set.values() for c in v]
        ceil = score_at(allc, [np.ones(len(c["fe"])) for c in allc], 0.0, args.tol, "frame")
        print(f"== generation '{gname}' {gen}: {n} candidates ({pos} matching truth) in {time.process_time() - t1:.0f} "
              f"CPU s; ceiling (all kept, de-duplicated): recall {ceil['recall']:.3f} ({ceil['found']}/"
              f"{ceil['n_scripted']}), in view {ceil['recall_in_view']:.3f} ({ceil['found_in_view']}/"
              f"{ceil['n_in_view']}), observable {ceil['recall_observable']:.3f}, precision {ceil['precision']:.3f} "
              f"({ceil['tp']}/{ceil['n_cand']})", flush=True)
        raw = score_at(allc, [np.ones(len(c["fe"])) for c in allc], 0.0, args.tol, "none")
        print(f"   before de-duplication: recall {raw['recall']:.3f} ({raw['found']}), in view "
              f"{raw['recall_in_view']:.3f} ({raw['found_in_view']}/{raw['n_in_view']}), observable "
              f"{raw['recall_observable']:.3f}", flush=True)
        ceil["before_dedupe"] = {k: raw[k] for k in ("recall", "found", "recall_in_view", "found_in_view",
                                                     "recall_observable")}
        for i_l2, l2 in enumerate(float(v) for v in args.l2.split(",")):
            first = gname == args.generation.split(",")[0] and i_l2 == 0
            _report(per_set, allc, base, summary, gname, gen, l2, first, n, pos, ceil, args)
    if args.csv:
        (args.csv / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    print(f"done in {time.time() - t0:.0f} s")
    return 0


def _report(per_set: dict[str, list[dict[str, Any]]], allc: list[dict[str, Any]], base: dict[str, dict[str, Any]],
            summary: dict[str, Any], gname: str, gen: dict[str, Any], l2: float, first: bool, n: int, pos: int,
            ceil: dict[str, Any], args: argparse.Namespace) -> None:
    """Cross-validate one (generation, l2), print and record it; the first also writes the
    figure and the whole-pool scorer."""
    cv = cross_validate(per_set, l2, args.tol, args.dedupe)
    op, f1 = operating_point(cv["pooled"], args.min_precision)
    print(f"-- {gname}, l2 {l2}, dedupe {args.dedupe}", flush=True)
    cols = ["threshold", "recall", "recall_in_view", "recall_observable", "precision", "f1", "found", "tp",
            "n_cand", "cand_closing_mae"]
    print(f"pooled CV: operating point (precision ≥ {args.min_precision}):\n{op[cols].to_string()}\n"
          f"best F1:\n{f1[cols].to_string()}", flush=True)
    fold_rows = []
    for s, fc in cv["folds"].items():
        r = fc[np.isclose(fc["threshold"], op["threshold"])].iloc[0]
        fop, ff1 = operating_point(fc, args.min_precision)
        fold_rows.append({"fold": s, **{k: r[k] for k in cols}, "fold_best_f1": ff1["f1"],
                          "fold_best_f1_thr": ff1["threshold"], "fold_rec_at_p70": fop["recall"]})
        print(f"  fold {s} at {op['threshold']:.2f}: recall {r['recall']:.3f} in view {r['recall_in_view']:.3f} "
              f"precision {r['precision']:.3f} ({int(r['tp'])}/{int(r['n_cand'])}) | default "
              f"{base[s]['recall']:.3f} / {base[s]['recall_in_view']:.3f} / {base[s]['precision']:.3f}", flush=True)
    summary[f"{gname} l2={l2}"] = {"generation": gen, "n_candidates": n, "n_positive": pos, "ceiling": ceil,
                      "operating_point": op.to_dict(), "best_f1": f1.to_dict(), "folds": fold_rows,
                      "coef_sd_across_folds": dict(zip(FEATURE_LISTS[args.features], map(float, cv["coef_sd"]),
                                                         strict=True))}
    if args.csv:
        args.csv.mkdir(parents=True, exist_ok=True)
        tag = (gname + f"_l2_{l2:g}").replace(" ", "_").replace("+", "p").replace(".", "")
        cv["pooled"].to_csv(args.csv / f"cv_pooled_{tag}.csv", index=False)
        for s, fc in cv["folds"].items():
            fc.to_csv(args.csv / f"cv_fold_{s}_{tag}.csv", index=False)
        pd.concat([c["fe"].assign(set=s, p_oof=p) for s in per_set for c, p in zip(per_set[s], cv["oof"][s],
                                                                                  strict=True)]).to_csv(
            args.csv / f"candidates_{tag}.csv", index=False)
    if args.figure and first:
        plot(cv, base, op, args.figure, f"impact candidate scorer, leave-one-set-out CV, generation '{gname}' "
             f"({n} candidates, 5 folds)")
    if args.out and first:
        X = np.concatenate([c["X"] for c in allc])
        y = np.concatenate([c["fe"]["label"].to_numpy(float) for c in allc])
        sc = ImpactScorer.fit(X, y, l2=l2, threshold=float(op["threshold"]), features=FEATURE_LISTS[args.features],
                              generation={**gen, "scorer_dedupe": args.dedupe}, info={
            "dedupe": args.dedupe,
            "trained_on": args.sets, "cache_tag": args.cache_tag, "n_candidates": len(y),
            "n_positive": int(y.sum()), "l2": l2, "tol": args.tol, "generation_name": gname,
            "threshold_rule": f"largest pooled leave-one-set-out recall at precision >= {args.min_precision}",
            "cv_operating_point": {k: float(op[k]) for k in cols},
            "command": "benchmarks/impacts_scorer.py " + " ".join(sys.argv[1:])})
        sc.save(args.out)
        print(f"scorer -> {args.out}; coefficients (standardised):")
        for k, v in sorted(zip(sc.features, sc.coef, strict=True), key=lambda kv: -abs(kv[1])):
            print(f"  {k:22s} {v:+.3f}")


if __name__ == "__main__":
    sys.exit(main())
