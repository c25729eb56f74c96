"""Issue 3's tie-in: the closed-loop step response predicted from F_CL(z) matches a lock-step run
of the real C controller against the real plant over vcan (friction off, 2^20 counts/rev).

The tolerance is rig.analysis.step's worst-case bound: each quantisation on the path (encoder
count, 1 mV command LSB, 1e-4 rad/s reference LSB) times the l1 norm of its impulse response
through the loop (docs/analysis.md, "Tie-in").
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from plant_py.config import load_plant_file
from rig.analysis.step import compare_step_response
from rig.bus.plantserver import PlantServer
from rig.inputs import ctrlconfig
from rig.runner import run_scenario

REPO = Path(__file__).resolve().parents[2]
SCN = REPO / "scenarios" / "step_fine_encoder.toml"
pytestmark = pytest.mark.usefixtures("no_strays")


def test_lockstep_step_response_matches_closed_loop_prediction(vcan: str, tmp_path: Path,
                                                               plant_server: PlantServer) -> None:
    res = run_scenario(SCN, vcan, tmp_path, mode="lockstep", plant_server=plant_server)
    assert res.error is None, res.error
    assert res.data is not None and res.data.cycles == res.cycles_expected
    cfg = ctrlconfig.load(REPO / "controller_c" / "config" / "fine_encoder.ini")
    plant = load_plant_file(SCN)
    n = res.data.cycles
    for ch in range(1, 5):
        truth = res.data.w_true_rad_s[:n, ch - 1]
        cmp_t = compare_step_response(truth, cfg, plant.channels[ch - 1], 1.0, channel=ch, kind="truth",
                                      voltage_lsb_v=1e-3, reference_lsb_rad_s=1e-4)
        print(f"ch{ch} truth: {cmp_t.summary()}")
        assert cmp_t.ok, cmp_t.summary()
        counts = res.data.counts[:n, ch - 1].astype(np.int64)
        cpr = cfg.channels[ch - 1].counts_per_rev
        w_enc = np.diff(counts, prepend=0) * (2 * math.pi / cpr) / cfg.dt_s
        cmp_e = compare_step_response(w_enc, cfg, plant.channels[ch - 1], 1.0, channel=ch, kind="encoder",
                                      voltage_lsb_v=1e-3, reference_lsb_rad_s=1e-4)
        print(f"ch{ch} encoder: {cmp_e.summary()}")
        assert cmp_e.ok, cmp_e.summary()
