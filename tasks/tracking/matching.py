"""Association building blocks: box IoU, appearance distance, gated Hungarian assignment.

Pure functions, no tracker state. :func:`linear_assignment` follows SORT's contract: it returns
``(matches, unmatched_rows, unmatched_cols)`` so a caller can chain matching stages.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

#: cost used for pairs that a gate forbids (finite so the solver always has a feasible answer)
INFEASIBLE = 1e6


def iou_matrix(a_xyxy: npt.ArrayLike, b_xyxy: npt.ArrayLike) -> FloatArray:
    """Pairwise IoU of boxes ``a`` (N, 4) and ``b`` (M, 4) in xyxy: returns (N, M) in [0, 1]."""
    a = np.asarray(a_xyxy, dtype=float).reshape(-1, 4)
    b = np.asarray(b_xyxy, dtype=float).reshape(-1, 4)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    ix1 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy1 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix2 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix2 - ix1, 0, None) * np.clip(iy2 - iy1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def cosine_distance(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """``1 − a·b`` for L2-normalised feature rows ``a`` (N, D), ``b`` (M, D): (N, M) in [0, 2]."""
    A = np.asarray(a, dtype=float)
    B = np.asarray(b, dtype=float)
    if A.size == 0 or B.size == 0:
        return np.zeros((len(A), len(B)))
    return np.clip(1.0 - A @ B.T, 0.0, 2.0)


def linear_assignment(cost: npt.ArrayLike, max_cost: float) -> tuple[IntArray, IntArray, IntArray]:
    """Minimum-cost one-to-one assignment of rows to columns, keeping pairs with cost ≤ max_cost.

    Args:
        cost: (N, M) costs; entries ≥ :data:`INFEASIBLE` (or non-finite) are forbidden.
        max_cost: pairs costing more are left unmatched.

    Returns:
        ``matches`` (K, 2) of (row, col), ``unmatched_rows`` (N−K,), ``unmatched_cols`` (M−K,).
    """
    C = np.asarray(cost, dtype=float)
    n, m = C.shape
    if n == 0 or m == 0:
        return np.zeros((0, 2), dtype=np.intp), np.arange(n), np.arange(m)
    C = np.where(np.isfinite(C), C, INFEASIBLE)
    rows, cols = linear_sum_assignment(np.minimum(C, INFEASIBLE))
    keep = C[rows, cols] <= max_cost
    matches = np.stack([rows[keep], cols[keep]], axis=1).astype(np.intp)
    un_rows = np.setdiff1d(np.arange(n), matches[:, 0])
    un_cols = np.setdiff1d(np.arange(m), matches[:, 1])
    return matches, un_rows, un_cols
