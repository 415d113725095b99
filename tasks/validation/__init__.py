"""Validation toolkit: agreement statistics, Bland–Altman, band agreement, Kinovea references,
pixel-error sensitivity, figures."""

from tasks.validation.agreement import (
    PAIR_COLUMNS,
    ValidationInputError,
    band_agreement,
    bland_altman,
    check_pairs,
    error_stats,
    grouped_errors,
    mae_table,
    read_pairs,
    summarize,
)
from tasks.validation.kinovea import read_kinovea, reference_speed, resolve_references
from tasks.validation.sensitivity import (
    SENSITIVITY_COLUMNS,
    SensitivityClip,
    clip_from_truth,
    clip_sensitivity,
    sensitivity_table,
)

__all__ = [
    "PAIR_COLUMNS",
    "SENSITIVITY_COLUMNS",
    "SensitivityClip",
    "ValidationInputError",
    "band_agreement",
    "bland_altman",
    "check_pairs",
    "clip_from_truth",
    "clip_sensitivity",
    "error_stats",
    "grouped_errors",
    "mae_table",
    "read_kinovea",
    "read_pairs",
    "reference_speed",
    "resolve_references",
    "sensitivity_table",
    "summarize",
]
