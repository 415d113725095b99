"""benchmarks/chunk_identity.py's comparison: what counts as the same chunk output (bitwise by
default; a float tolerance only where asked; shapes, dtypes, NaN patterns and non-float values
always exact)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "chunk_identity.py"


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("chunk_identity", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_arrays_match_only_bitwise_unless_a_tolerance_is_given() -> None:
    compare = _module().compare_arrays
    a = np.array([1.0, np.nan, 3.0])
    assert compare(a, a.copy()) == (True, "bitwise equal")
    b = a.copy()
    b[0] = np.nextafter(1.0, 2.0)
    assert not compare(a, b)[0]
    assert compare(a, b, atol=1e-12)[0]
    assert not compare(a, np.array([1.0, 2.0, 3.0]), atol=1.0)[0]  # NaN pattern always exact
    assert not compare(a, a.astype(np.float32))[0]  # dtype
    assert not compare(a, a[:2])[0]  # shape
    assert compare(np.array(["x", "y"]), np.array(["x", "y"]))[0]
    assert not compare(np.array([1, 2]), np.array([1, 3]), atol=5.0)[0]  # integers: exact


def test_dump_folders_compare_file_by_file_and_report_missing_chunks(tmp_path: Path) -> None:
    compare_dirs = _module().compare_dirs
    for name, h in (("base", 1.0), ("same", 1.0), ("other", 2.0)):
        d = tmp_path / name / "clip"
        d.mkdir(parents=True)
        np.savez(d / "chunk_0.npz", hm_H=np.full((2, 3, 3), h), lm_name=np.array(["a", "b"]))
    assert compare_dirs(tmp_path / "base", tmp_path / "same")[0]
    ok, lines = compare_dirs(tmp_path / "base", tmp_path / "other")
    assert not ok and "hm_H" in lines[0]
    (tmp_path / "base" / "clip" / "chunk_1.npz").write_bytes((tmp_path / "base" / "clip" / "chunk_0.npz").read_bytes())
    ok, lines = compare_dirs(tmp_path / "base", tmp_path / "same")
    assert not ok and any("missing" in ln for ln in lines)
    assert not compare_dirs(tmp_path / "nothing", tmp_path / "same")[0]
