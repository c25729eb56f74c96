"""Sim tier: the memo's Tables A1/A2 as docs/scoring.md "The memo's tables" prints them.

Pinned here, and checked against the doc's own text:
* every row: the memo's values, the rig before the fit (profiles v1, instantaneous velocity), the
  rig now (fitted profiles, interval velocity) and the residual, exactly as ``rig memo-tables``
  prints them;
* the convention evidence: rows matched per velocity convention with the v1 and the fitted profiles;
* the nonlinear term's direction (it lowers R_wdot of both 0.25 w_r1 rows, as in the memo) and the
  small-signal pole radii that show why it had to move ahead of D(z).
"""

from __future__ import annotations

import functools
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rig.analysis.model import LoopController, PlantParams, build_loop
from rig.inputs import ctrlconfig, scenario
from rig.score.metrics import Score, score, scored_reference_accel
from rig.sim import closedloop, memotables

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "scoring.md"


@pytest.fixture(scope="module")
def c_lib(c_build: Path) -> Path:
    return c_build


@functools.cache
def _rows() -> list[memotables.Row]:
    return memotables.rows()


def _cell(s: Score) -> str:
    return f"{s.delay_s * 1e3:.0f} / {s.R_w:.3f} / {s.R_wdot:.3f}"


def _resid(r: memotables.Row) -> str:
    return (f"{r.now.delay_s * 1e3 - r.memo.delay_ms:+.0f} / {r.now.R_w - r.memo.R_w:+.3f} / "
            f"{r.now.R_wdot - r.memo.R_wdot:+.3f}")


def _doc_section() -> str:
    text = DOC.read_text()
    return text.split("## The memo's tables")[1].split("\n## ")[0]


def test_doc_table_is_the_computed_table(c_lib: Path) -> None:
    """Every row of the doc's table equals what rig memo-tables computes (all 13, none left out)."""
    want = []
    for r in _rows():
        m = r.memo
        ok = "".join("✓" if f else "✗" for f in memotables.matches(r.now, m))
        want.append((r.label, r.scenario, f"{m.delay_ms:.0f} / {m.R_w:.2f} / {m.R_wdot:.2f}", _cell(r.v1),
                     _cell(r.now), _resid(r), ok))
    cells = r" \| ([^|]+?)" * 4
    got = re.findall(r"^\| (A[12]\.\d+) \| ([\w.-]+)" + cells + r" \| ([✓✗]{3}) \|$", _doc_section(), re.M)
    assert got == want


def _counts(rs: list[tuple[Score, memotables.MemoResult]]) -> tuple[int, int, int]:
    n = [memotables.matches(s, m) for s, m in rs]
    return sum(a for a, _, _ in n), sum(b for _, b, _ in n), sum(c for _, _, c in n)


def test_doc_counts_are_the_computed_counts(c_lib: Path) -> None:
    rs = _rows()
    sec = _doc_section()
    for col in ("v1", "now"):
        d, w, a = _counts([(getattr(r, col), r.memo) for r in rs])
        assert f"**{col}**: delay equal in {d} of 13, R_w within ±0.01 in {w}, R_ẇ within ±0.03 in {a}" in sec


@functools.cache
def _convention_counts(profiles_kind: str, velocity: str) -> tuple[int, int, int]:
    out = []
    for _label, name in memotables.ROWS:
        scn = scenario.load(REPO / "scenarios" / f"{name}.toml")
        if profiles_kind == "v1":
            scn = memotables.v1_variant(scn)
        scn = replace(scn, acceptance=replace(scn.acceptance, velocity=velocity))
        assert scn.memo_case is not None
        out.append((closedloop.simulate(scn).scores[0], memotables.MEMO_RESULTS[scn.memo_case]))
    return _counts(out)


@pytest.mark.parametrize("profiles_kind", ["v1", "fitted"])
@pytest.mark.parametrize("velocity", ["instant", "interval"])
def test_doc_convention_evidence(c_lib: Path, profiles_kind: str, velocity: str) -> None:
    d, w, a = _convention_counts(profiles_kind, velocity)
    row = f"| {profiles_kind} | {velocity} | {d} | {w} | {a} |"
    assert row in DOC.read_text().split("### Which velocity")[1].split("\n## ")[0], row


def test_nonlinear_term_direction(c_lib: Path) -> None:
    """Memo Table A2 against A1 lowers R_wdot at J 4e-3 and 2e-3 (0.34 -> 0.33, 0.59 -> 0.53). Ours
    (docs/scoring.md): lower at both, in both columns."""
    now = {r.label: r.now for r in _rows()}
    v1 = {r.label: r.v1 for r in _rows()}
    assert now["A2.1"].R_wdot < now["A1.3"].R_wdot and v1["A2.1"].R_wdot < v1["A1.3"].R_wdot
    assert now["A2.2"].R_wdot < now["A1.6"].R_wdot and v1["A2.2"].R_wdot < v1["A1.6"].R_wdot


def _pole_radius_nl(J: float, ahead_of_dz: bool) -> float:
    """Small-signal loop with the stiction term at e_w = w = 0: ahead of D(z) (the law) or after it."""
    ctl = LoopController.from_config(ctrlconfig.load(REPO / "controller_c" / "config" / "memo_nl.ini"))
    plant = PlantParams(J=J)
    if ahead_of_dz:
        return build_loop(ctl, plant, nl_small_signal=True).pole_radius()
    lin = build_loop(ctl, plant)
    (n0, n1, n2), (d1, d2) = ctl.dz
    dt = ctl.dt
    c_num = np.polyadd(np.polymul([ctl.kp * (1 + ctl.ki * dt), -ctl.kp], [n0, n1, n2]),
                       np.polymul(ctl.nl_c * np.array([1.0, -1.0]), [1.0, d1, d2]))
    return replace(lin, c_num=np.asarray(c_num, dtype=float)).pole_radius()


def test_dz_gain_at_dc_and_nyquist() -> None:
    """docs/scoring.md: D(z) of memo.ini has gain 0.105 at DC and 0.23 at the Nyquist frequency."""
    ch = ctrlconfig.load(REPO / "controller_c" / "config" / "memo.ini").channels[0]
    (n0, n1, n2), (d1, d2) = ctrlconfig.normalized_dz(ch)
    assert round((n0 + n1 + n2) / (1 + d1 + d2), 3) == 0.105
    assert round((n0 - n1 + n2) / (1 - d1 + d2), 2) == 0.23
    assert "0.105 at DC and 0.23 at the Nyquist" in _doc_section()


def test_nonlinear_term_small_signal_pole_radii(c_lib: Path) -> None:
    """docs/scoring.md: after D(z) the term destabilises the loop near w = 0 even at J 4e-3; ahead of it
    (the law as shipped) J 4e-3 is stable and J 2e-3 only just not (friction bounds that cycle)."""
    got = {(J, ahead): round(_pole_radius_nl(J, ahead), 3) for J in (4e-3, 2e-3) for ahead in (True, False)}
    assert got == {(4e-3, True): 0.783, (2e-3, True): 1.038, (4e-3, False): 1.21, (2e-3, False): 1.532}
    sec = _doc_section()
    for (J, ahead), v in got.items():
        assert f"{v:.3f}" in sec, (J, ahead, v)


def test_largest_command_on_the_memo_rows(c_lib: Path) -> None:
    """docs/profiles.md: 20.1 V at most (J 6e-3, w_r1) with the fitted profiles, far below 47 V."""
    peak = {}
    for _label, name in memotables.ROWS:
        r = closedloop.simulate(scenario.load(REPO / "scenarios" / f"{name}.toml"))
        peak[name] = float(np.max(np.abs(r.u_V)))
    assert max(peak, key=lambda k: peak[k]) == "j6e-3_wr1" and round(peak["j6e-3_wr1"], 1) == 20.1


def test_trapezoid_equals_the_angle_difference(c_lib: Path) -> None:
    """docs/scoring.md "Which velocity": the trapezoid of the truth against the exact interval average
    (theta_k - theta_k-1)/dt and its difference: the same l on all 13 rows, R_w within 0.001, R_wdot
    within 0.003."""
    for _label, name in memotables.ROWS:
        r = closedloop.simulate(scenario.load(REPO / "scenarios" / f"{name}.toml"))
        wi = np.diff(r.theta_rad[:, 0], prepend=0.0) / r.dt_s
        ref_acc = scored_reference_accel(r.w_ref[:, 0], r.wdot_ref[:, 0], r.dt_s, "interval")
        exact = score(wi, r.w_ref[:, 0], np.diff(wi, prepend=0.0) / r.dt_s, ref_acc, r.dt_s)
        trap = r.scores[0]
        assert exact.l == trap.l, name
        assert abs(exact.R_w - trap.R_w) < 1e-3 and abs(exact.R_wdot - trap.R_wdot) < 3e-3, name


def test_memo_delays_one_sample_longer_on_ten_rows(c_lib: Path) -> None:
    """docs/scoring.md: the memo's delay is 20 ms longer than the v1 (instantaneous) one on 10 of 13 rows."""
    assert sum(round(r.memo.delay_ms - r.v1.delay_s * 1e3) == 20 for r in _rows()) == 10


def test_cli_prints_every_row(c_lib: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from rig import cli

    assert cli.main(["memo-tables", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["row"] for r in doc] == [label for label, _ in memotables.ROWS]
    assert cli.main(["memo-tables"]) == 0
    out = capsys.readouterr().out
    assert all(f"{label} " in out for label, _ in memotables.ROWS) and "now: delay equal 11/13" in out
