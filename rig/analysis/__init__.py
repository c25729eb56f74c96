"""Frequency-domain and describing-function analysis of a controller config (`rig analyze`).

See docs/analysis.md. Core entry points:

* :func:`build_loop` / :func:`analyse`: F_o(z) = L D G, margins, poles, bandwidth;
* :func:`analyse_df`: Coulomb-friction describing function against the transformed loop;
* :func:`predict_step_response` / :func:`compare_step_response`: F_CL(z) step response and the
  quantisation tolerance a real run must meet.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.analysis.describing import DFReport, LimitCycle, analyse_df, friction_df
    from rig.analysis.margins import LoopReport, analyse
    from rig.analysis.model import Loop, LoopController, PlantParams, build_loop, normalise_compensator
    from rig.analysis.step import (
        StepComparison,
        Tolerance,
        closed_loop_signals,
        compare_step_response,
        predict_step_response,
        quantisation_tolerance,
    )

# Imported on first use (PEP 562): these modules import scipy, which `rig run` and `rig --help`
# (they only need rig.analysis.options) should not pay for: seconds in the emulated VM.
_HOME = {
    "DFReport": "describing", "LimitCycle": "describing", "analyse_df": "describing",
    "friction_df": "describing",
    "LoopReport": "margins", "analyse": "margins",
    "Loop": "model", "LoopController": "model", "PlantParams": "model", "build_loop": "model",
    "normalise_compensator": "model",
    "StepComparison": "step", "Tolerance": "step", "closed_loop_signals": "step",
    "compare_step_response": "step", "predict_step_response": "step", "quantisation_tolerance": "step",
}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"rig.analysis.{_HOME[name]}"), name)
    raise AttributeError(f"module 'rig.analysis' has no attribute {name!r}")


__all__ = [
    "DFReport", "LimitCycle", "Loop", "LoopController", "LoopReport", "PlantParams", "StepComparison",
    "Tolerance", "analyse", "analyse_df", "build_loop", "closed_loop_signals", "compare_step_response",
    "friction_df", "normalise_compensator", "predict_step_response", "quantisation_tolerance",
]
