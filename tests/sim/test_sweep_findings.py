"""Sim tier: the findings docs/sweeps.md states for the two shipped sweeps, from a run of each.

Both sweeps run whole (2346 and 882 cases, about a second each in the C batch kernel, serially),
and every figure the doc's sections (a) and (b) claim is checked here against the rows, and the
doc's text against these figures.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import pytest

from rig.sweep import runner, spec

REPO = Path(__file__).resolve().parents[2]
DOC = (REPO / "docs" / "sweeps.md").read_text()


@functools.cache
def _rows(name: str, tmp: str) -> list[dict[str, Any]]:
    sw = spec.load(REPO / "scenarios" / "sweeps" / f"{name}.toml")
    out = Path(tmp) / name
    res = runner.run(sw, out, executor="serial", progress=False)
    assert res.n_done == sw.n_cases
    return list(runner.read_rows(out / "cases.csv"))


@pytest.fixture(scope="module")
def jks(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[float, float], dict[str, Any]]:
    rows = _rows("j_ks_wr1", str(tmp_path_factory.mktemp("sweep")))
    return {(round(r["plant.J_kgm2"], 7), round(r["plant.ks_Nm_rad"], 7)): r for r in rows}


@pytest.fixture(scope="module")
def tstr(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[int, float, float], dict[str, Any]]:
    rows = _rows("ts_tr_small_wr1", str(tmp_path_factory.mktemp("sweep")))
    return {(int(r["controller.nl_enable"]), round(r["plant.Ts_Nm"], 4), round(r["plant.Tr_Nm"], 4)): r
            for r in rows}


def test_j_ks_the_memo_range(jks: dict) -> None:
    memo = {k: r for k, r in jks.items() if 2e-3 - 1e-9 <= k[0] <= 6e-3 + 1e-9 and k[1] <= 3e-2 + 1e-9}
    failed = sorted(k for k, r in memo.items() if not r["pass"])
    assert (len(memo), len(memo) - len(failed)) == (651, 648)
    assert failed == [(6e-3, 0.0), (6e-3, 1e-3), (6e-3, 2e-3)]
    assert [round(jks[k]["R_w"], 4) for k in failed] == [0.1014, 0.1007, 0.1002]
    worst = (max(r["R_w"] for r in memo.values()), max(r["R_wdot"] for r in memo.values()),
             max(r["delay_s"] for r in memo.values()))
    assert (round(worst[0], 3), round(worst[1], 3), round(worst[2], 3)) == (0.101, 0.332, 0.06)
    assert "648/651 cases" in DOC and "R_ẇ = 0.332" in DOC and "delay ≤ 60 ms" in DOC
    assert "(R_w 0.1014, 0.1007, 0.1002" in DOC


def test_j_ks_the_low_inertia_boundary(jks: dict) -> None:
    ks_all = sorted({k[1] for k in jks})
    assert all(not jks[(J, ks)]["pass"] for J in (1e-3, 1.2e-3, 1.4e-3) for ks in ks_all)
    assert all(jks[(1.6e-3, ks)]["pass"] for ks in ks_all)
    r14, r16 = jks[(1.4e-3, 2.5e-2)], jks[(1.6e-3, 2.5e-2)]
    assert (round(r14["R_wdot"], 2), round(r16["R_wdot"], 2)) == (1.23, 0.34)
    assert "J = 1.4e-3, ks = 2.5e-2: R_ẇ = 1.23" in DOC and "0.34 at J = 1.6e-3" in DOC


def test_j_ks_the_high_inertia_boundary(jks: dict) -> None:
    Js = sorted({k[0] for k in jks})
    highest = {ks: max(J for J in Js if jks[(J, ks)]["pass"]) for ks in sorted({k[1] for k in jks})}
    assert (round(min(highest.values()), 7), round(max(highest.values()), 7)) == (5.6e-3, 6.2e-3)
    assert round(jks[(9e-3, 2.5e-2)]["R_w"], 3) == 0.155
    assert "J = 5.6e-3 to 6.2e-3" in DOC and "0.155 at J = 9e-3" in DOC


def test_ts_tr_the_nonlinear_term_helps(tstr: dict) -> None:
    ok = {k: r for k, r in tstr.items() if r["status"] == "ok"}
    cells = {k[1:] for k in ok}
    assert len(tstr) - len(ok) == 274 and len(cells) == 304
    lowers_wdot = sum(ok[(1, *c)]["R_wdot"] < ok[(0, *c)]["R_wdot"] for c in cells)
    lowers_w = sum(ok[(1, *c)]["R_w"] < ok[(0, *c)]["R_w"] for c in cells)
    passes = [sum(bool(ok[(nl, *c)]["pass"]) for c in cells) for nl in (0, 1)]
    assert (lowers_wdot, lowers_w, passes) == (302, 304, [102, 141])
    nom = [ok[(nl, 0.25, 0.2)] for nl in (0, 1)]
    assert [(round(r["R_w"], 3), round(r["R_wdot"], 3)) for r in nom] == [(0.102, 0.402), (0.099, 0.381)]
    assert "lowers R_ẇ in 302 of the 304 cells and R_w in all 304" in DOC
    assert "102 of 304 cells pass without the term and 141 with it" in DOC
    assert "nl off R_w 0.102, R_ẇ 0.402; nl on R_w 0.099, R_ẇ 0.381" in DOC


def test_ts_tr_friction_drives_r_wdot(tstr: dict) -> None:
    ok = {k: r for k, r in tstr.items() if r["status"] == "ok"}
    for nl, lo, hi in ((0, 0.324, (0.518, 0.687)), (1, 0.3, (0.506, 0.671))):
        assert round(ok[(nl, 0.125, 0.1)]["R_wdot"], 3) == lo
        top = [r["R_wdot"] for k, r in ok.items() if k[0] == nl and k[1] == 0.375]
        assert (round(min(top), 3), round(max(top), 3)) == hi
    assert "0.324 at the lowest friction to 0.518–0.687 at T_S = 0.375" in DOC
