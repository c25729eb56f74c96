"""rig sweep over a [platform] base: platform.cue_scale and platform.mass_kg (aliases cue_scale, mass)
through the same keys mechanism as the plant and controller keys; each case runs with the platform's
loads (plant_py.platload) and gives the scores of its emitted scenario's own simulation."""

from __future__ import annotations

import math
from pathlib import Path

from rig.inputs import scenario
from rig.sim import closedloop
from rig.sweep import emit, evaluate, spec

REPO = Path(__file__).resolve().parents[2]
BASE = REPO / "scenarios" / "sweeps" / "platform_heave_pitch_base.toml"
SWEEP = f'''
name = "p"
base = "{BASE}"
[[axis]]
key = "cue_scale"
values = [0.5, 1.0]
[[axis]]
key = "mass"
values = [300.0, 600.0]
'''


def _write(tmp: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def test_a_case_scores_as_its_emitted_scenario_and_the_mass_matters(tmp_path: Path) -> None:
    sw = spec.load(_write(tmp_path, SWEEP))
    plan = evaluate.Plan(str(sw.base), str(sw.path.parent), tuple(sw.keys), sw.fingerprint)
    rows = evaluate.evaluate_chunk(plan, [(i, sw.case(i)) for i in (2, 3)])
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert rows[0]["R_w"] != rows[1]["R_w"]  # 300 kg against 600 kg: the loads changed the run
    dest = tmp_path / "case3.toml"
    emit.emit_case(sw, 3, dest)
    scn = scenario.load(dest)
    assert scn.platform is not None and scn.platform.geometry.mass_kg == 600.0
    assert [c.fraction for c in scn.platform.cue.cues] == [0.5, -0.3]
    res = closedloop.simulate(scn)
    for c in range(4):
        for m in ("R_w", "R_wdot", "delay_s"):
            assert math.isclose(rows[1][f"ch{c + 1}_{m}"], getattr(res.scores[c], m), rel_tol=0, abs_tol=0)
