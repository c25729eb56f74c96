"""The memo's published results (its Tables A1 and A2, docs/reference.md §4), keyed by case.

Input data for scoring: the scenario loader validates ``memo_case`` against it, the report prints
it beside our values. The memo ran its own, unpublished profiles, so these are a comparison, not a
pass/fail criterion (the bounds are).
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.inputs.acceptance import Bounds


@dataclass(frozen=True)
class MemoResult:
    delay_ms: float
    R_w: float
    R_wdot: float
    table: str  # "A1" (linear law) or "A2" (with the nonlinear term)
    note: str = ""


def memo_key(profile: str, J_kgm2: float, ks_Nm_rad: float, nonlinear: bool = False) -> str:
    """Case key into MEMO_RESULTS, e.g. memo_key("0.25wr1", 4e-3, 2.5e-2) = "0.25wr1/J4e-3/ks2.5e-2"."""
    return f"{profile}{'_nl' if nonlinear else ''}/J{_sci(J_kgm2)}/ks{_sci(ks_Nm_rad)}"


def _sci(x: float) -> str:
    """4e-3 -> "4e-3", 2.5e-2 -> "2.5e-2", 0 -> "0" (the memo's notation)."""
    if x == 0.0:
        return "0"
    mant, exp = f"{x:.6e}".split("e")
    mant = mant.rstrip("0").rstrip(".")
    return f"{mant}e{int(exp)}"


_A2_NOTE = "Table A2 prints R_w = 0.9; 0.09 is meant (docs/reference.md §4)"

# docs/reference.md §4 table = memo Tables A1 and A2 (with the memo's own, unpublished profiles).
MEMO_RESULTS: dict[str, MemoResult] = {
    "wr1/J4e-3/ks2.5e-2": MemoResult(40, 0.07, 0.20, "A1"),
    "wr2/J4e-3/ks2.5e-2": MemoResult(60, 0.08, 0.27, "A1"),
    "0.25wr1/J4e-3/ks2.5e-2": MemoResult(60, 0.10, 0.34, "A1"),
    "wr1/J2e-3/ks2.5e-2": MemoResult(40, 0.05, 0.29, "A1"),
    "wr2/J2e-3/ks2.5e-2": MemoResult(40, 0.06, 0.43, "A1"),
    "0.25wr1/J2e-3/ks2.5e-2": MemoResult(40, 0.09, 0.59, "A1", "memo: R_wdot over (friction)"),
    "wr1/J6e-3/ks2.5e-2": MemoResult(60, 0.12, 0.28, "A1", "memo: R_w over bound (initial overshoot)"),
    "wr2/J6e-3/ks2.5e-2": MemoResult(60, 0.12, 0.33, "A1", "memo: R_w over bound (initial overshoot)"),
    "0.25wr1/J6e-3/ks2.5e-2": MemoResult(60, 0.10, 0.35, "A1"),
    "wr1/J4e-3/ks0": MemoResult(40, 0.10, 0.35, "A1"),
    "wr2/J4e-3/ks0": MemoResult(60, 0.08, 0.26, "A1"),
    "0.25wr1_nl/J4e-3/ks2.5e-2": MemoResult(60, 0.09, 0.33, "A2", _A2_NOTE),
    "0.25wr1_nl/J2e-3/ks2.5e-2": MemoResult(40, 0.09, 0.53, "A2", _A2_NOTE),
}


def memo_bounds_met(key: str, bounds: Bounds | None = None) -> bool:
    """Did the memo's own result for this case meet the bounds?"""
    b = bounds or Bounds()
    m = MEMO_RESULTS[key]
    return not [name for name, v, lim in (("R_w", m.R_w, b.R_w_max), ("R_wdot", m.R_wdot, b.R_wdot_max),
                                           ("delay", m.delay_ms / 1000.0, b.delay_max_s))
                 if lim is not None and v > lim + 1e-9]
