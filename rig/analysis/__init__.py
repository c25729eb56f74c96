"""Frequency-domain and describing-function analysis of a controller config (`rig analyze`).

See docs/analysis.md. Core entry points:

* :func:`build_loop` / :func:`analyse`: F_o(z) = L D G, margins, poles, bandwidth;
* :func:`analyse_df`: Coulomb-friction describing function against the transformed loop;
* :func:`predict_step_response` / :func:`compare_step_response`: F_CL(z) step response and the
  quantisation tolerance a real run must meet.
"""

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

__all__ = [
    "DFReport", "LimitCycle", "Loop", "LoopController", "LoopReport", "PlantParams", "StepComparison",
    "Tolerance", "analyse", "analyse_df", "build_loop", "closed_loop_signals", "compare_step_response",
    "friction_df", "normalise_compensator", "predict_step_response", "quantisation_tolerance",
]
