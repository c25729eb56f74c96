"""`rig sweep`: located errors before any case runs, the same rows from every executor, resume
after an interrupt, and --emit-case reproducing a row through `rig run`'s scenario loader."""

from __future__ import annotations

import copy
import csv
import functools
import hashlib
import json
import math
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from plant_py.errors import PlantError as PlantErrorT
from rig.errors import ConfigError
from rig.inputs import scenario
from rig.inputs.acceptance import Bounds
from rig.score.metrics import Score
from rig.sim import closedloop
from rig.sweep import evaluate, runner, spec

REPO = Path(__file__).resolve().parents[2]
BASE = REPO / "scenarios" / "small_wr1.toml"

GOOD = f'''
name = "t"
base = "{BASE}"
samples = 12
seed = 5
chunk = 7
[[axis]]
key = "controller.nl_enable"
values = [0, 1]
[[axis]]
key = "J"
lo = 2e-3
hi = 6e-3
n = 3
[[random]]
key = "T_S"
dist = "uniform"
lo = 0.1
hi = 0.4
[[random]]
key = "plant.ch2.Tr_Nm"
dist = "normal"
mean = 0.2
sd = 0.05
[[random]]
key = "profile.scale"
dist = "choice"
values = [0.25, 1.0]
'''


def _write(tmp: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("edit, key, what", [
    (("key = \"J\"", "key = \"Jx\""), "axis[2].key", "unknown parameter 'Jx'"),
    (("key = \"J\"", "key = \"plant.ch5.J_kgm2\""), "axis[2].key", "channel must be"),
    (("key = \"J\"", "key = \"controller.gain\""), "axis[2].key", "unknown parameter"),
    (("n = 3", "n = 0"), "axis[2].n", "empty range"),
    (("hi = 6e-3", "hi = 1e-3"), "axis[2].hi", "empty range"),
    (("values = [0, 1]", "values = []"), "axis[1].values", "empty range"),
    (("dist = \"uniform\"", "dist = \"gauss\""), "random[1].dist", "bad distribution"),
    (("sd = 0.05", "sd = -1"), "random[2].sd", "bad distribution"),
    (("lo = 0.1\nhi = 0.4", "lo = 0.4\nhi = 0.1"), "random[1].hi", "bad distribution"),
    (("values = [0.25, 1.0]", "values = []"), "random[3].values", "bad distribution"),
    (("values = [0, 1]", "values = [0, 1.5]"), "axis[1].values[2]", "integers"),
    (("seed = 5", "seed = 5\nbogus = 1"), "bogus", "unknown key"),
])
def test_bad_sweep_is_a_located_error(tmp_path: Path, edit: tuple[str, str], key: str, what: str) -> None:
    assert edit[0] in GOOD
    p = _write(tmp_path, GOOD.replace(edit[0], edit[1], 1))
    with pytest.raises(ConfigError) as ei:
        spec.load(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: {key}: "), msg
    assert what in msg


def test_cli_bad_sweep_is_exit_2_before_any_case(tmp_path: Path) -> None:
    p = _write(tmp_path, GOOD.replace("key = \"J\"", "key = \"Jx\""))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "rig.cli", "sweep", str(p), "--out", str(out)],
                       capture_output=True,
                       text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2
    assert f"{p}: axis[2].key: unknown parameter 'Jx'" in r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_case_list_is_deterministic(tmp_path: Path) -> None:
    a = spec.load(_write(tmp_path, GOOD))
    b = spec.load(_write(tmp_path, GOOD, "t2.toml"))
    assert a.n_cases == 2 * 3 * 12
    assert [a.case(i) for i in range(a.n_cases)] == [b.case(i) for i in range(b.n_cases)]
    assert a.case(0)["controller.nl_enable"] == 0 and a.case(a.n_cases - 1)["controller.nl_enable"] == 1


def _rows(out: Path) -> dict[int, list[str]]:
    with (out / "cases.csv").open() as fh:
        return {int(r[0]): r for r in list(csv.reader(fh))[1:]}


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory: pytest.TempPathFactory, c_build: Path) -> tuple[spec.Sweep, Path]:
    tmp = tmp_path_factory.mktemp("sweep")
    _cold_caches()  # the rows come from this run's own evaluations
    sw = spec.load(_write(tmp, GOOD))
    res = runner.run(sw, tmp / "serial", executor="serial", progress=False)
    assert res.n_done == sw.n_cases and not res.interrupted
    return sw, tmp / "serial"


def test_failed_cases_are_rows_with_reasons(serial_run: tuple[spec.Sweep, Path]) -> None:
    sw, out = serial_run
    rows = list(runner.read_rows(out / "cases.csv"))
    assert len(rows) == sw.n_cases and [r["case"] for r in rows] == list(range(sw.n_cases))
    failed = [r for r in rows if r["status"] == "failed"]
    assert failed and all("Tr_Nm: must be <=" in r["reason"] for r in failed)  # T_S drawn below T_R
    assert any(r["status"] == "ok" for r in rows)
    assert (out / "cases.jsonl").read_text().count("\n") == sw.n_cases


@pytest.mark.parametrize("kind", ["pool", "dask"])
def test_same_rows_from_every_executor(serial_run: tuple[spec.Sweep, Path], tmp_path: Path,
                                       kind: str) -> None:
    if kind == "dask":
        pytest.importorskip("distributed")
    sw, out = serial_run
    res = runner.run(sw, tmp_path / kind, executor=kind, workers=2, progress=False)
    assert res.workers == 2
    assert _rows(tmp_path / kind) == _rows(out)


def test_interrupt_keeps_finished_cases_and_resume_completes(serial_run: tuple[spec.Sweep, Path],
                                                             tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    sw, out = serial_run
    real = runner.evaluate_chunk
    calls = {"n": 0}

    def flaky(plan, items):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(plan, items)

    monkeypatch.setattr(runner, "evaluate_chunk", flaky)
    res = runner.run(sw, tmp_path / "r", executor="serial", progress=False)
    assert res.interrupted and res.n_done == 3 * sw.chunk
    assert "--resume" in runner.interrupted_message("s.toml", tmp_path, res)
    with (tmp_path / "r" / "cases.csv").open("a") as fh:
        fh.write("999,0.1,torn")  # a torn last line is cut off on resume
    monkeypatch.setattr(runner, "evaluate_chunk", real)
    res2 = runner.run(sw, tmp_path / "r", executor="serial", progress=False, resume=True)
    assert not res2.interrupted and res2.n_done == sw.n_cases
    assert _rows(tmp_path / "r") == _rows(out)


def test_resume_refuses_a_changed_sweep(serial_run: tuple[spec.Sweep, Path], tmp_path: Path) -> None:
    sw, out = serial_run
    other = spec.load(_write(tmp_path, GOOD.replace("seed = 5", "seed = 6")))
    with pytest.raises(ConfigError, match="changed"):
        runner.run(other, out, executor="serial", progress=False, resume=True)


def test_emitted_case_reproduces_its_row(serial_run: tuple[spec.Sweep, Path], tmp_path: Path) -> None:
    from rig.sweep.emit import emit_case

    sw, out = serial_run
    rows = {r["case"]: r for r in runner.read_rows(out / "cases.csv")}
    n = next(i for i in range(sw.n_cases - 1, -1, -1) if rows[i]["status"] == "ok")  # nl on: controller INI
    paths = emit_case(sw, n, tmp_path / "em" / "case.toml")
    assert [p.suffix for p in paths] == [".toml", ".ini"]
    res = closedloop.simulate(scenario.load(paths[0]))
    for c in range(4):
        s = res.scores[c]
        assert (s.R_w, s.R_wdot, s.delay_s) == (rows[n][f"ch{c + 1}_R_w"], rows[n][f"ch{c + 1}_R_wdot"],
                                                rows[n][f"ch{c + 1}_delay_s"])


# docs/sweeps.md "Keys": each alias is the short name of one field (the plant's parameter names of
# docs/plant.md: J, ks, f, kt/Ra, T_S static and T_R running friction, the load torque).
ALIAS_FIELDS = {"J": "plant.J_kgm2", "ks": "plant.ks_Nm_rad", "f": "plant.f_Nms_rad",
                "kt_ra": "plant.kt_ra_Nm_V", "Ts": "plant.Ts_Nm", "T_S": "plant.Ts_Nm", "Tr": "plant.Tr_Nm",
                "T_R": "plant.Tr_Nm", "load": "plant.load_Nm", "scale": "profile.scale",
                "delay": "profile.delay_s", "delay_s": "profile.delay_s", "kind": "profile.kind",
                "mass": "platform.mass_kg", "cue_scale": "platform.cue_scale",
                **{k: f"controller.{k}" for k in ("kp", "ki", "a1", "a2", "a3", "b1", "b2", "b3", "nl_enable",
                                                   "nl_c", "nl_alpha", "nl_beta", "v_limit_volt",
                                                   "counts_per_rev")}}


@pytest.mark.parametrize("alias", sorted(ALIAS_FIELDS))
def test_every_alias_resolves_to_its_own_field(alias: str) -> None:
    p = spec.resolve_key(alias, "s.toml", "axis[0].key")
    assert p.key == ALIAS_FIELDS[alias]
    # the field is named after its alias: T_R -> Tr_Nm, kt_ra -> kt_ra_Nm_V, delay -> delay_s
    assert p.name.replace("_", "").lower().startswith(alias.replace("_", "").lower())
    assert spec.resolve_key(p.key, "s.toml", "axis[0].key") == p  # the canonical key is the same


def test_no_alias_is_left_untested() -> None:
    assert set(spec.ALIASES) == set(ALIAS_FIELDS)


def _s(R_w: float, R_wdot: float, delay_s: float, at_limit: bool = False) -> Score:
    return Score(R_w=R_w, R_wdot=R_wdot, delay_s=delay_s, l=0, N=100, at_limit=at_limit)


def test_severity_is_the_worst_ratio_of_each_value_to_its_own_bound() -> None:
    """docs/sweeps.md: severity = max over gated channels and bounds of value / bound."""
    b = Bounds(R_w_max=0.1, R_wdot_max=0.5, delay_max_s=0.06)
    assert evaluate.severity([_s(0.05, 0.4, 0.0)] * 4, b, [1]) == pytest.approx(0.8)  # R_wdot 0.4/0.5
    assert evaluate.severity([_s(0.09, 0.1, 0.0)] * 4, b, [1]) == pytest.approx(0.9)  # R_w 0.09/0.1
    assert evaluate.severity([_s(0.01, 0.1, 0.03)] * 4, b, [1]) == pytest.approx(0.5)  # delay 0.03/0.06
    chans = [_s(0.01, 0.1, 0.0), _s(0.2, 0.1, 0.0), _s(0.01, 0.1, 0.0), _s(0.01, 0.1, 0.0)]
    assert evaluate.severity(chans, b, [1, 3]) == pytest.approx(0.2)  # ch2 is not gated
    assert evaluate.severity(chans, b, [1, 2]) == pytest.approx(2.0)  # > 1: fails
    assert evaluate.severity([_s(0.05, 0.4, 0.0)] * 4, Bounds(0.1, None, 0.06), [1]) == pytest.approx(0.5)
    # a bound that is off skips that value only, not the bounds after it
    assert evaluate.severity([_s(0.05, 0.4, 0.0)] * 4, Bounds(None, 0.5, 0.06), [1]) == pytest.approx(0.8)
    assert evaluate.severity([_s(0.05, 0.1, 0.03)] * 4, Bounds(None, None, 0.06), [1]) == pytest.approx(0.5)
    assert evaluate.severity([_s(0.05, 0.4, 0.0, at_limit=True)] * 4, b, [1]) == math.inf
    assert evaluate.severity([_s(math.nan, 0.4, 0.0)] * 4, b, [1]) == math.inf
    assert evaluate.severity([_s(0.0, 0.0, 0.0)] * 4, Bounds(0.0, 0.0, 0.0), [1]) == 0.0
    assert evaluate.severity([_s(0.1, 0.0, 0.0)] * 4, Bounds(0.0, 0.5, 0.06), [1]) == math.inf


# -- the sweep file itself (rig.sweep.spec): the [plot] table, the [[random]] draws, value checks.
# Every bad file is a ConfigError naming file and key; a good one gives what it says.

HEAD = f'''
name = "t"
base = "{BASE}"
samples = 4
seed = 3
[[axis]]
key = "J"
lo = 2e-3
hi = 6e-3
n = 3
[[axis]]
key = "ks"
values = [0.0, 0.5]
[[axis]]
key = "controller.nl_enable"
values = [0, 1]
[[axis]]
key = "kind"
values = ["wr1", "zero"]
'''

PLOT = '''
[plot]
x = "J"
y = "plant.ks_Nm_rad"
'''


def _load_text(tmp: Path, text: str) -> spec.Sweep:
    p = tmp / "s.toml"
    p.write_text(text)
    return spec.load(p)


def _bad_load(tmp: Path, text: str, key: str, what: str) -> None:
    p = tmp / "s.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        spec.load(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: {key}: "), msg
    assert what in msg, msg


def test_plot_defaults_and_canonical_keys(tmp_path: Path) -> None:
    sw = _load_text(tmp_path, HEAD + PLOT)
    assert sw.plot == spec.PlotSpec("plant.J_kgm2", "plant.ks_Nm_rad")
    assert sw.plot.metrics == ("R_w", "R_wdot", "delay_s") and sw.plot.facet is None
    assert sw.plot.regions == () and not (sw.plot.log_x or sw.plot.log_y or sw.plot.stability)
    assert _load_text(tmp_path, HEAD).plot is None


def test_plot_with_everything(tmp_path: Path) -> None:
    text = HEAD + PLOT + '''metrics = ["severity", "pass"]
facet = "controller.nl_enable"
log_x = true
log_y = false
stability = true
[[plot.region]]
x = [2e-3, 4e-3]
y = [0, 1]
label = "memo"
[[plot.region]]
x = [3e-3, 3e-3]
y = [0.25, 0.5]
'''
    p = _load_text(tmp_path, text).plot
    assert p is not None
    assert p.metrics == ("severity", "pass") and p.facet == "controller.nl_enable"
    assert p.log_x and not p.log_y and p.stability
    assert p.regions == (spec.Region((2e-3, 4e-3), (0.0, 1.0), "memo"),
                         spec.Region((3e-3, 3e-3), (0.25, 0.5), ""))
    assert all(isinstance(v, float) for r in p.regions for v in (*r.x, *r.y))


XY = '[plot]\nx = "J"\ny = "ks"\n'


@pytest.mark.parametrize("plot, key, what", [
    ('plot = 1\n', "plot", "must be a table"),
    ('[plot]\ny = "ks"\n', "plot.x", "missing"),
    ('[plot]\nx = "J"\n', "plot.y", "missing"),
    ('[plot]\nx = "J"\ny = "ks"\nbogus = 1\n', "plot.bogus", "unknown key"),
    ('[plot]\nx = "f"\ny = "ks"\n', "plot.x", "is not swept"),
    ('[plot]\nx = "J"\ny = "Ts"\n', "plot.y", "is not swept (swept: plant.J_kgm2, plant.ks_Nm_rad"),
    ('[plot]\nx = "J"\ny = "nope"\n', "plot.y", "unknown parameter"),
    ('[plot]\nx = "kind"\ny = "ks"\n', "plot.x", "must be a numeric parameter"),
    ('[plot]\nx = "J"\ny = "kind"\n', "plot.y", "must be a numeric parameter"),
    ('[plot]\nx = "J"\ny = "ks"\nmetrics = []\n', "plot.metrics", "must be a non-empty list"),
    ('[plot]\nx = "J"\ny = "ks"\nmetrics = "R_w"\n', "plot.metrics", "must be a non-empty list"),
    ('[plot]\nx = "J"\ny = "ks"\nmetrics = ["R_w", "bogus"]\n', "plot.metrics", "(got ['R_w', 'bogus'])"),
    ('[plot]\nx = "J"\ny = "ks"\nfacet = "Tr"\n', "plot.facet", "is not swept"),
    ('[plot]\nx = "J"\ny = "ks"\nlog_x = 1\n', "plot.log_x", "must be true or false (got 1)"),
    ('[plot]\nx = "J"\ny = "ks"\nlog_y = "yes"\n', "plot.log_y", "must be true or false"),
    ('[plot]\nx = "J"\ny = "ks"\nstability = 0\n', "plot.stability", "must be true or false"),
    ('[plot]\nx = "J"\ny = "ks"\nregion = 1\n', "plot.region", "must be an array of tables"),
    ('[plot]\nx = "J"\ny = "ks"\nregion = [1]\n', "plot.region[1]", "must be a table"),
    (XY + '[[plot.region]]\nx = [0, 1]\ny = [0, 1]\nz = 1\n', "plot.region[1].z",
     "unknown key"),
    (XY + '[[plot.region]]\ny = [0, 1]\n', "plot.region[1].x", "must be [lo, hi]"),
    (XY + '[[plot.region]]\nx = [0, 1]\ny = [0, 1, 2]\n', "plot.region[1].y",
     "must be [lo, hi] with lo <= hi (got [0, 1, 2])"),
    (XY + '[[plot.region]]\nx = [0, 1]\ny = [1, 0]\n', "plot.region[1].y", "lo <= hi"),
    (XY + '[[plot.region]]\nx = [0, true]\ny = [0, 1]\n', "plot.region[1].x", "lo <= hi"),
    (XY + '[[plot.region]]\nx = [0, "1"]\ny = [0, 1]\n', "plot.region[1].x", "lo <= hi"),
    (XY + '[[plot.region]]\nx = [0, 1]\ny = [0, 1]\n[[plot.region]]\nx = [0, 1]\n'
     'y = [0, 1]\nlabel = 3\n', "plot.region[2].label", "must be a string"),
])
def test_bad_plot_is_a_located_error(tmp_path: Path, plot: str, key: str, what: str) -> None:
    text = plot + HEAD if plot.startswith("plot =") else HEAD + plot  # a top-level key before the tables
    _bad_load(tmp_path, text, key, what)


RANDOMS = f'''
name = "r"
base = "{BASE}"
samples = 4000
seed = 11
[[random]]
key = "J"
dist = "uniform"
lo = 2e-3
hi = 6e-3
[[random]]
key = "ks"
dist = "loguniform"
lo = 0.01
hi = 1.0
[[random]]
key = "Tr"
dist = "normal"
mean = 0.2
sd = 0.05
[[random]]
key = "controller.counts_per_rev"
dist = "choice"
values = [1024, 4096, 8192]
'''


def test_random_draws_follow_their_distributions(tmp_path: Path) -> None:
    sw = _load_text(tmp_path, RANDOMS)
    assert sw.n_cases == 4000
    cases = [sw.case(i) for i in range(sw.n_cases)]
    j = np.array([c["plant.J_kgm2"] for c in cases])
    ks = np.array([c["plant.ks_Nm_rad"] for c in cases])
    tr = np.array([c["plant.Tr_Nm"] for c in cases])
    cpr = [c["controller.counts_per_rev"] for c in cases]
    assert j.min() >= 2e-3 and j.max() < 6e-3 and abs(j.mean() - 4e-3) < 1e-4
    assert ks.min() >= 0.01 and ks.max() <= 1.0
    assert abs(np.log(ks).mean() - 0.5 * (math.log(0.01) + math.log(1.0))) < 0.1  # uniform in log
    assert abs(tr.mean() - 0.2) < 0.005 and abs(tr.std() - 0.05) < 0.005
    assert set(cpr) == {1024, 4096, 8192} and all(type(v) is int for v in cpr)
    assert all(type(c["plant.J_kgm2"]) is float for c in cases[:5])
    assert [r.dist for r in sw.randoms] == ["uniform", "loguniform", "normal", "choice"]
    assert sw.randoms[3].args == (1024, 4096, 8192) and sw.randoms[2].args == (0.2, 0.05)
    # the same file draws the same cases; another seed others
    assert [sw.case(i) for i in range(20)] == [_load_text(tmp_path, RANDOMS).case(i) for i in range(20)]
    other = _load_text(tmp_path, RANDOMS.replace("seed = 11", "seed = 12"))
    assert [other.case(i)["plant.J_kgm2"] for i in range(20)] != list(j[:20])


def test_case_index_outside_the_list_is_an_error(tmp_path: Path) -> None:
    sw = _load_text(tmp_path, RANDOMS)
    with pytest.raises(ConfigError, match=r"case 4000 outside 0\.\.3999"):
        sw.case(4000)
    with pytest.raises(ConfigError, match="case -1 outside"):
        sw.case(-1)
    assert sw.cases([0, 3999])[1][0] == 3999


def _rand(body: str) -> str:
    return f'name = "r"\nbase = "{BASE}"\nsamples = 2\n[[random]]\n' + body


@pytest.mark.parametrize("body, key, what", [
    ('key = "J"\ndist = "loguniform"\nlo = 0.0\nhi = 1.0\n', "random[1].lo",
     "loguniform needs lo > 0 (got 0.0)"),
    ('key = "J"\ndist = "loguniform"\nlo = -1.0\nhi = 1.0\n', "random[1].lo", "loguniform needs lo > 0"),
    ('key = "J"\ndist = "uniform"\nlo = 1.0\nhi = 1.0\n', "random[1].hi", "needs lo < hi (got 1.0, 1.0)"),
    ('key = "J"\ndist = "loguniform"\nlo = 2.0\nhi = 1.0\n', "random[1].hi", "needs lo < hi"),
    ('key = "J"\ndist = "normal"\nmean = 1.0\nsd = 0.0\n', "random[1].sd", "sd must be > 0 (got 0.0)"),
    ('key = "J"\ndist = "normal"\nmean = 1.0\n', "random[1].sd", "missing"),
    ('key = "J"\ndist = "normal"\nmean = nan\nsd = 1.0\n', "random[1].mean",
     "must be a finite number (got nan)"),
    ('key = "J"\ndist = "uniform"\nlo = true\nhi = 1.0\n', "random[1].lo", "must be a finite number"),
    ('key = "J"\ndist = "uniform"\nlo = "0"\nhi = 1.0\n', "random[1].lo", "must be a finite number"),
    ('key = "J"\ndist = "uniform"\nlo = 0.0\nhi = inf\n', "random[1].hi", "must be a finite number"),
    ('key = "J"\ndist = "uniform"\nlo = 0.0\nhi = 1.0\nmean = 1\n', "random[1].mean", "unknown key"),
    ('key = "J"\ndist = "choice"\nvalues = 3\n', "random[1].values", "choice needs a non-empty list"),
    ('key = "J"\ndist = "choice"\nlo = 1\n', "random[1].lo", "unknown key"),
    ('key = "controller.nl_enable"\ndist = "uniform"\nlo = 0.0\nhi = 1.0\n', "random[1].dist",
     'takes only dist = "choice"'),
    ('key = "kind"\ndist = "normal"\nmean = 0.0\nsd = 1.0\n', "random[1].dist", "takes only"),
    ('key = "J"\n', "random[1].dist", "bad distribution None"),
    ('key = "kind"\ndist = "choice"\nvalues = ["wr1", 3]\n', "random[1].values[2]", "takes strings (got 3)"),
    ('key = "kind"\ndist = "choice"\nvalues = ["wr3"]\n', "random[1].values[1]",
     "profile kind must be one of"),
    ('key = "controller.nl_enable"\ndist = "choice"\nvalues = [1, 0.5]\n', "random[1].values[2]",
     "takes integers (got 0.5)"),
    ('key = "controller.nl_enable"\ndist = "choice"\nvalues = [true]\n', "random[1].values[1]",
     "takes integers (got True)"),
    ('key = "J"\ndist = "choice"\nvalues = [1e-3, false]\n', "random[1].values[2]", "takes finite numbers"),
    ('key = "J"\ndist = "choice"\nvalues = [1e-3, nan]\n', "random[1].values[2]", "takes finite numbers"),
    ('key = "J"\ndist = "choice"\nvalues = ["1e-3"]\n', "random[1].values[1]", "takes finite numbers"),
    ('dist = "choice"\nvalues = [1]\n', "random[1].key", "must be a parameter name (got None)"),
    ('key = ""\ndist = "choice"\nvalues = [1]\n', "random[1].key", "must be a parameter name"),
])
def test_bad_random_is_a_located_error(tmp_path: Path, body: str, key: str, what: str) -> None:
    _bad_load(tmp_path, _rand(body), key, what)


def test_random_table_must_be_a_table(tmp_path: Path) -> None:
    text = f'name = "r"\nbase = "{BASE}"\nsamples = 2\nrandom = [1]\n'
    _bad_load(tmp_path, text, "random[1]", "must be a table")


def test_values_keep_their_types(tmp_path: Path) -> None:
    """Floats are floats (an int written for a float parameter too), ints and strings as written."""
    sw = _load_text(tmp_path, HEAD)
    by = {a.param.key: a.values for a in sw.axes}
    assert by["plant.ks_Nm_rad"] == (0.0, 0.5) and all(type(v) is float for v in by["plant.ks_Nm_rad"])
    assert by["controller.nl_enable"] == (0, 1) and all(type(v) is int for v in by["controller.nl_enable"])
    assert by["profile.kind"] == ("wr1", "zero")
    assert by["plant.J_kgm2"] == pytest.approx((2e-3, 4e-3, 6e-3))
    text = HEAD.replace("values = [0.0, 0.5]", "values = [0, 1]")
    assert all(type(v) is float for v in _load_text(tmp_path, text).axes[1].values)


@pytest.mark.parametrize("alias, canonical", sorted(spec.ALIASES.items()))
def test_every_alias_names_its_parameter(alias: str, canonical: str) -> None:
    p = spec.resolve_key(alias, "f", "k")
    assert p.key == canonical and p.channel is None
    assert p.group == canonical.split(".")[0] and p.name == canonical.split(".")[1]


def test_resolved_parameters_carry_group_channel_and_type() -> None:
    assert spec.resolve_key("plant.ch3.J_kgm2", "f", "k") == spec.Param(
        "plant.ch3.J_kgm2", "plant", 3, "J_kgm2", "float")
    assert spec.resolve_key("plant.counts_per_rev", "f", "k").kind == "int"
    assert spec.resolve_key("controller.ch1.nl_enable", "f", "k") == spec.Param(
        "controller.ch1.nl_enable", "controller", 1, "nl_enable", "int")
    assert spec.resolve_key("controller.kp", "f", "k").kind == "float"
    assert spec.resolve_key("controller", "f", "k") == spec.Param(
        "controller", "controller", None, "file", "str")
    assert spec.resolve_key("profile.ch4.kind", "f", "k") == spec.Param(
        "profile.ch4.kind", "profile", 4, "kind", "str")
    assert spec.resolve_key("profile.scale", "f", "k").kind == "float"
    for bad in ("plant.ch0.J_kgm2", "plant.ch5.J_kgm2"):
        with pytest.raises(ConfigError, match=r"f: k: .*channel must be ch1\.\.ch4"):
            spec.resolve_key(bad, "f", "k")
    for bad in ("plant.kp", "controller.J_kgm2", "profile.J_kgm2", "plant", "bogus.J_kgm2",
                "plant.chx.J_kgm2"):
        with pytest.raises(ConfigError, match="unknown parameter"):
            spec.resolve_key(bad, "f", "k")


# -- rig.sweep.evaluate: each row is the one-case path's numbers (docs/sweeps.md) ---------------------
# The evaluator's caches are cleared first: a row must be the same whether or not an earlier case
# of this process built the same controller, profile or base.

def _cold_caches() -> None:
    evaluate._PROFILES.clear()
    evaluate._CTRLS.clear()
    evaluate._PLATFORMS.clear()
    evaluate._base.cache_clear()


SLOW = f'''
name = "slow"
base = "{REPO / "scenarios" / "load_change.toml"}"
samples = 1
[[axis]]
key = "plant.ch3.J_kgm2"
values = [3e-3, 5e-3]
[[axis]]
key = "profile.ch4.scale"
values = [0.5]
[[axis]]
key = "controller.ch2.kp"
values = [0.9]
'''


def _check_row(sw: spec.Sweep, row: dict[str, object], n: int, tmp: Path) -> None:
    from rig.sweep.emit import emit_case

    assert row["case"] == n and row["status"] == "ok" and row["reason"] == ""
    assert {k: row[k] for k in sw.keys} == sw.case(n)
    paths = emit_case(sw, n, tmp / f"em{n}" / "case.toml")
    scn = scenario.load(paths[0])
    res = closedloop.simulate(scn)
    for c in range(4):
        s = res.scores[c]
        assert (row[f"ch{c + 1}_R_w"], row[f"ch{c + 1}_R_wdot"], row[f"ch{c + 1}_delay_s"]) == \
            (s.R_w, s.R_wdot, s.delay_s)
    acc = scn.acceptance
    gated = acc.channels
    assert row["R_w"] == max(res.scores[c - 1].R_w for c in gated)
    assert row["R_wdot"] == max(res.scores[c - 1].R_wdot for c in gated)
    assert row["delay_s"] == max(res.scores[c - 1].delay_s for c in gated)
    assert row["severity"] == evaluate.severity(res.scores, acc.bounds, gated)
    assert row["pass"] == all(acc.bounds.passes(res.scores[c - 1]) for c in gated)
    assert row["sat_frac"] == pytest.approx(float(res.saturated.mean()))
    assert row["stuck_s"] == pytest.approx(float(res.stuck.sum(axis=0).max()) * scn_dt(scn))


def scn_dt(scn: scenario.Scenario) -> float:
    from rig.inputs import ctrlconfig

    return ctrlconfig.load(scn.controller).dt_s


def test_rows_of_the_simulation_path_are_the_one_case_path(tmp_path: Path, c_build: Path) -> None:
    """A base with plant events runs through closedloop.simulate_core, not the batch kernel."""
    _cold_caches()
    sw = spec.load(_write(tmp_path, SLOW))
    plan = evaluate.Plan(str(sw.base), str(sw.path.parent), sw.keys, sw.fingerprint)
    assert not evaluate._base(plan.base, plan.fingerprint).fast
    rows = evaluate.evaluate_chunk(plan, sw.cases([1, 0]))
    assert [r["case"] for r in rows] == [1, 0]  # in the order asked
    assert rows[0]["ch3_R_w"] != rows[1]["ch3_R_w"]  # the swept J of ch3 made a difference
    for r in rows:
        _check_row(sw, r, int(r["case"]), tmp_path)  # type: ignore[call-overload]


def test_rows_of_the_batch_kernel_are_the_one_case_path(tmp_path: Path, c_build: Path) -> None:
    _cold_caches()
    text = SLOW.replace(str(REPO / "scenarios" / "load_change.toml"), str(BASE))
    sw = spec.load(_write(tmp_path, text))
    plan = evaluate.Plan(str(sw.base), str(sw.path.parent), sw.keys, sw.fingerprint)
    assert evaluate._base(plan.base, plan.fingerprint).fast
    rows = evaluate.evaluate_chunk(plan, sw.cases([0, 1]))
    for r in rows:
        _check_row(sw, r, int(r["case"]), tmp_path)  # type: ignore[call-overload]
    again = evaluate.evaluate_chunk(plan, sw.cases([1]))  # warm caches: the same row
    assert again[0] == rows[1]


def test_a_case_that_cannot_be_built_is_a_failed_row(tmp_path: Path) -> None:
    _cold_caches()
    text = SLOW.replace("values = [3e-3, 5e-3]", "values = [3e-3, -1.0]")
    sw = spec.load(_write(tmp_path, text))
    plan = evaluate.Plan(str(sw.base), str(sw.path.parent), sw.keys, sw.fingerprint)
    bad = evaluate.evaluate_chunk(plan, sw.cases([1]))[0]
    assert bad["status"] == "failed" and bad["pass"] is False and bad["severity"] == math.inf
    assert bad["reason"].startswith("PlantError: plant.ch3.J_kgm2")
    assert {k: bad[k] for k in sw.keys} == sw.case(1)
    for k in ("R_w", "R_wdot", "delay_s", "sat_frac", "stuck_s", *(f"ch{c}_{m}" for c in range(1, 5)
                                                                   for m in ("R_w", "R_wdot", "delay_s"))):
        assert math.isnan(bad[k]), k
    assert set(bad) == {"case", *sw.keys, *evaluate.RESULT_COLS}  # the columns of an ok row, no more


def test_profile_overrides() -> None:
    """An all-channel profile key sets the default and every channel's own value; a channel key
    only that channel; a kind other than csv drops the csv-only keys; the base stays as it was."""
    doc = {"profile": {"kind": "csv", "file": "a.csv", "column": "w", "scale": 1.0,
                       "ch2": {"scale": 0.5, "kind": "csv", "file": "b.csv"}, "ch3": {"delay_s": 0.1}},
           "name": "x"}
    before = copy.deepcopy(doc)
    d = evaluate.apply_profile(doc, {"profile.scale": 0.25})
    assert d["profile"]["scale"] == 0.25 and d["profile"]["ch2"]["scale"] == 0.25
    assert "scale" not in d["profile"]["ch3"] and d["profile"]["file"] == "a.csv"
    assert doc == before
    d = evaluate.apply_profile(doc, {"profile.ch3.delay_s": 0.2, "profile.ch4.scale": 2.0})
    assert d["profile"]["ch3"] == {"delay_s": 0.2} and d["profile"]["ch4"] == {"scale": 2.0}
    assert d["profile"]["scale"] == 1.0 and d["profile"]["ch2"]["scale"] == 0.5
    d = evaluate.apply_profile(doc, {"profile.kind": "wr1"})
    assert d["profile"]["kind"] == "wr1" and "file" not in d["profile"] and "column" not in d["profile"]
    assert d["profile"]["ch2"]["kind"] == "wr1" and "file" not in d["profile"]["ch2"]
    d = evaluate.apply_profile(doc, {"profile.ch1.kind": "wr2"})
    assert d["profile"]["ch1"] == {"kind": "wr2"} and d["profile"]["file"] == "a.csv"  # csv stays csv
    assert d["profile"]["ch2"]["file"] == "b.csv"
    only = evaluate.apply_profile({"name": "y"}, {"profile.ch2.scale": 3.0})
    assert only["profile"] == {"ch2": {"scale": 3.0}}
    assert evaluate.apply_profile(doc, {}) == doc
    chans = {f"ch{n}": {"scale": float(n), "kind": "csv", "file": f"{n}.csv"} for n in (1, 2, 3, 4)}
    every = {"profile": {"kind": "csv", "file": "a.csv", "scale": 1.0, **chans}}
    d = evaluate.apply_profile(every, {"profile.scale": 0.5, "profile.kind": "wr2"})
    for n in (1, 2, 3, 4):  # the first and the last channel too
        assert d["profile"][f"ch{n}"] == {"scale": 0.5, "kind": "wr2"}, n
    timed = {**doc, "duration_s": 3.0}
    assert evaluate.apply_profile(timed, {"profile.kind": "wr1"})["duration_s"] == 3.0  # the base's own


def test_plant_overrides() -> None:
    from plant_py.model import ChannelParams

    base = (ChannelParams(),) * 4
    out = evaluate.plant_for(base, {"plant.J_kgm2": 5e-3, "plant.ch2.J_kgm2": 6e-3,
                                    "plant.ch3.ks_Nm_rad": 0.5})
    assert [p.J_kgm2 for p in out] == [5e-3, 6e-3, 5e-3, 5e-3]  # the channel key over the all-channel one
    assert [p.ks_Nm_rad for p in out] == [base[0].ks_Nm_rad] * 2 + [0.5, base[0].ks_Nm_rad]
    assert evaluate.plant_for(base, {}) == base
    with pytest.raises(PlantErrorT, match=r"plant\.ch4\.") as ei:
        evaluate.plant_for(base, {"plant.ch4.J_kgm2": -1.0})
    assert ei.value.field == "J_kgm2"
    with pytest.raises(PlantErrorT, match=r"plant\.ch1\."):
        evaluate.plant_for(base, {"plant.J_kgm2": -1.0})


def test_the_lru_keeps_the_newest() -> None:
    lru = evaluate._LRU(2)
    assert lru.put("a", 1) == 1 and lru.put("b", 2) == 2 and lru.put("c", 3) == 3
    assert list(lru) == ["b", "c"] and lru.size == 2 and lru["b"] == 2 and lru["c"] == 3


@pytest.mark.parametrize(("base_a", "base_b", "over"), [
    ("small_wr1.toml", "nominal_wr1.toml", {"controller.nl_enable": 1}),  # other profile, same controller
    ("small_wr1.toml", "nl_small_wr1.toml", {"controller.v_limit_volt": 40.0}),  # other controller file
])
def test_cases_of_two_sweeps_in_one_process_do_not_share_cached_inputs(
        tmp_path: Path, c_build: Path, base_a: str, base_b: str, over: dict) -> None:
    """A Dask worker lives across sweeps (and one process may run several): the profiles and
    controllers cached per case must belong to the sweep's own base, not to the same overrides of
    an earlier sweep with another base (seen: the 0.25 w_r1 sweep scored on the w_r1 profile)."""
    def plan(base: str) -> evaluate.Plan:
        key = next(iter(over))
        text = (f'name = "t"\nbase = "{REPO / "scenarios" / base}"\n'
                f'[[axis]]\nkey = "{key}"\nvalues = [{over[key]}]\n')
        return runner.plan_of(spec.load(_write(tmp_path, text, f"{base}.sweep.toml")))

    def row(p: evaluate.Plan) -> tuple[float, float]:
        r = evaluate.evaluate_chunk(p, [(0, over)])[0]
        return r["R_w"], r["R_wdot"]

    a, b = plan(base_a), plan(base_b)
    evaluate._PROFILES.clear()
    evaluate._CTRLS.clear()
    alone = row(a)
    row(b)  # fills the caches with the same overrides of another base
    assert row(a) == alone != row(b)


def _top(body: str) -> str:
    return f'base = "{BASE}"\n' + body


@pytest.mark.parametrize("text, key, what", [
    ('name = 3\n' + _top('[[axis]]\nkey = "J"\nvalues = [1e-3]\n'), "name", "must be a string"),
    ('description = 3\n' + _top('[[axis]]\nkey = "J"\nvalues = [1e-3]\n'), "description", "must be a string"),
    ('[[axis]]\nkey = "J"\nvalues = [1e-3]\n', "base", "missing (the base scenario TOML"),
    ('base = 3\n[[axis]]\nkey = "J"\nvalues = [1e-3]\n', "base", "missing"),
    ('base = "nope.toml"\n[[axis]]\nkey = "J"\nvalues = [1e-3]\n', "base", "no such file: "),
    (_top('samples = 0\n[[axis]]\nkey = "J"\nvalues = [1e-3]\n'), "samples",
     "must be an integer >= 1 (got 0)"),
    (_top('samples = true\n[[axis]]\nkey = "J"\nvalues = [1e-3]\n'), "samples", "must be an integer >= 1"),
    (_top('seed = -1\n[[axis]]\nkey = "J"\nvalues = [1e-3]\n'), "seed", "must be an integer >= 0 (got -1)"),
    (_top('chunk = 0\n[[axis]]\nkey = "J"\nvalues = [1e-3]\n'), "chunk", "must be an integer >= 1 (got 0)"),
    (_top('chunk = 1.5\n[[axis]]\nkey = "J"\nvalues = [1e-3]\n'), "chunk", "must be an integer >= 1"),
    (_top('axis = 3\n'), "axis", "must be an array of tables ([[axis]])"),
    (_top('random = {}\n'), "random", "must be an array of tables ([[random]])"),
    (_top(''), "axis", "nothing to sweep"),
    (_top('[[axis]]\nkey = "J"\nvalues = [1e-3]\n[[axis]]\nkey = "plant.J_kgm2"\nvalues = [2e-3]\n'),
     "axis[2].key", "plant.J_kgm2 is swept twice"),
    (_top('samples = 2\n[[axis]]\nkey = "J"\nvalues = [1e-3]\n[[random]]\nkey = "J"\ndist = "choice"\n'
          'values = [1e-3]\n'), "random[1].key", "is swept twice"),
    (_top('[[random]]\nkey = "J"\ndist = "choice"\nvalues = [1e-3]\n'), "samples",
     "missing (number of Monte"),
    (_top('samples = 10000000\n[[axis]]\nkey = "J"\nvalues = [1e-3, 2e-3]\n'), "samples",
     "20000000 cases is more than 10000000"),
    (_top('[[axis]]\nkey = "controller"\nvalues = ["none.ini"]\n'), "axis.values[0]",
     "no such controller file"),
    (_top('axis = [3]\n'), "axis[1]", "must be a table"),
    (_top('[[axis]]\nkey = "J"\nvalues = [1e-3]\nlog = 1\n'), "axis[1].log", "must be true or false (got 1)"),
    (_top('[[axis]]\nkey = "J"\nvalues = [1e-3]\nlo = 1\n'), "axis[1].lo", "give either values or lo/hi/n"),
    (_top('[[axis]]\nkey = "J"\nvalues = [1e-3]\nn = 1\n'), "axis[1].n", "give either values"),
    (_top('[[axis]]\nkey = "J"\nvalues = [1e-3, 1e-3]\n'), "axis[1].values", "repeated value"),
    (_top('[[axis]]\nkey = "J"\nvalues = 3\n'), "axis[1].values", "empty range: must be a non-empty list"),
    (_top('[[axis]]\nkey = "controller.nl_enable"\nlo = 0\nhi = 1\nn = 2\n'), "axis[1].values",
     "controller.nl_enable takes a list of values"),
    (_top('[[axis]]\nkey = "J"\nhi = 1\nn = 2\n'), "axis[1].lo", "missing"),
    (_top('[[axis]]\nkey = "J"\nlo = 1\nn = 2\n'), "axis[1].hi", "missing"),
    (_top('[[axis]]\nkey = "J"\nlo = 1\nhi = "2"\nn = 2\n'), "axis[1].hi", "must be a finite number"),
    (_top('[[axis]]\nkey = "J"\nlo = 1\nhi = 2\n'), "axis[1].n", "must be an integer (got None)"),
    (_top('[[axis]]\nkey = "J"\nlo = 1\nhi = 2\nn = true\n'), "axis[1].n", "must be an integer"),
    (_top('[[axis]]\nkey = "J"\nlo = 1\nhi = 1\nn = 2\n'), "axis[1].hi", "empty range: lo = hi with n = 2"),
    (_top('[[axis]]\nkey = "J"\nlo = 0\nhi = 1\nn = 2\nlog = true\n'), "axis[1].lo",
     "a log axis needs lo > 0 (got 0.0)"),
    (_top('[[axis]]\nkey = 3\nvalues = [1]\n'), "axis[1].key", "must be a parameter name (got 3)"),
])
def test_bad_top_level_and_axis_are_located_errors(tmp_path: Path, text: str, key: str, what: str) -> None:
    _bad_load(tmp_path, text, key, what)


def test_not_toml_and_unreadable_are_errors(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text("name = [\n")
    with pytest.raises(ConfigError, match=rf"^{p}: not valid TOML: "):
        spec.load(p)
    with pytest.raises(ConfigError, match=r"missing\.toml: cannot read sweep: No such file or directory$"):
        spec.load(tmp_path / "missing.toml")


def test_axes_and_defaults(tmp_path: Path) -> None:
    sw = _load_text(tmp_path, _top('[[axis]]\nkey = "J"\nlo = 1e-3\nhi = 1e-1\nn = 3\nlog = true\n'
                                   '[[axis]]\nkey = "ks"\nlo = 0.5\nhi = 0.5\nn = 1\n'))
    assert sw.name == "s" and sw.description == "" and sw.samples == 1 and sw.seed == 0 and sw.chunk == 64
    assert sw.axes[0].values == pytest.approx((1e-3, 1e-2, 1e-1)) and sw.axes[0].log
    assert sw.axes[1].values == (0.5,) and not sw.axes[1].log
    assert sw.keys == ("plant.J_kgm2", "plant.ks_Nm_rad") and sw.grid_shape == (3, 1) and sw.n_cases == 3
    assert [p.key for p in sw.params] == list(sw.keys)
    assert sw.case(2) == {"plant.J_kgm2": pytest.approx(1e-1), "plant.ks_Nm_rad": 0.5}
    assert sw.base == BASE.resolve() and sw.plot is None and len(sw.fingerprint) == 16
    other = _load_text(tmp_path, _top('name = "n"\n[[axis]]\nkey = "J"\nlo = 1e-3\nhi = 1e-1\nn = 3\n'))
    assert other.name == "n" and other.axes[0].values == pytest.approx((1e-3, 0.0505, 1e-1))
    assert other.fingerprint != sw.fingerprint  # the file's text is in it


def test_controller_overrides() -> None:
    """controller_for: an all-channel key sets every channel, a channel key one (and wins over the
    all-channel one whatever their order), a1..a3 / b1..b3 set one coefficient of D(z), nl_enable is
    a flag, "controller" swaps the whole file; the result has passed the INI parser."""
    from rig.inputs import ctrlconfig

    _cold_caches()
    base = ctrlconfig.load(REPO / "controller_c" / "config" / "memo.ini")
    over = {"controller.ch3.b1": 0.25, "controller.a2": 0.5, "controller.ch2.kp": 1.5, "controller.kp": 0.75,
            "controller.ch4.a3": -0.125, "controller.nl_enable": 1}
    cfg = evaluate.controller_for(base, str(REPO), over, "fp")
    ch = cfg.channels
    assert [c.kp for c in ch] == [0.75, 1.5, 0.75, 0.75]
    assert all(c.a[1] == 0.5 and c.a[0] == base.channels[0].a[0] for c in ch)
    assert ch[3].a == (base.channels[3].a[0], 0.5, -0.125) and ch[0].a[2] == base.channels[0].a[2]
    assert ch[2].b == (0.25, base.channels[2].b[1], base.channels[2].b[2]) and ch[1].b == base.channels[1].b
    assert all(c.nl_enable is True for c in ch)
    assert cfg == ctrlconfig.loads(ctrlconfig.dumps(cfg), "controller")
    assert evaluate.controller_for(base, str(REPO), {}, "fp") == base
    nl = evaluate.controller_for(base, str(REPO / "controller_c" / "config"),
                                 {"controller": "faults.ini", "controller.ch1.v_limit_volt": 20.0}, "fp")
    faults = ctrlconfig.load(REPO / "controller_c" / "config" / "faults.ini")
    assert nl.channels[0].v_limit_volt == 20.0 and nl.channels[1:] == faults.channels[1:]
    with pytest.raises(ConfigError):
        evaluate.controller_for(base, str(REPO), {"controller.ch1.counts_per_rev": 0}, "fp")


# -- a [platform] base (docs/sweeps.md, docs/platform.md): its keys, and its cases in the C kernel ----
# equal to the one-case path (rig.sim with the platform's loads) value for value

PLAT_BASE = REPO / "scenarios" / "sweeps" / "platform_heave_pitch_base.toml"
PLAT = f'''
name = "p"
base = "{PLAT_BASE}"
[[axis]]
key = "cue_scale"
values = [0.5, 1.0]
[[axis]]
key = "mass"
values = [300.0, 600.0]
'''


def test_platform_keys_resolve_through_the_aliases(tmp_path: Path) -> None:
    sw = spec.load(_write(tmp_path, PLAT))
    assert sw.n_cases == 4 and sw.keys == ("platform.cue_scale", "platform.mass_kg")
    assert sw.case(1) == {"platform.cue_scale": 0.5, "platform.mass_kg": 600.0}
    assert [(p.group, p.channel, p.name, p.kind) for p in sw.params] == [
        ("platform", None, "cue_scale", "float"), ("platform", None, "mass_kg", "float")]
    for name in spec.PLATFORM_KEYS:
        prm = spec.resolve_key(f"platform.{name}", "s", "axis[1].key")
        assert (prm.key, prm.group, prm.channel, prm.name, prm.kind) == (
            f"platform.{name}", "platform", None, name, "float")


@pytest.mark.parametrize("edit, what", [
    (("values = [300.0, 600.0]", "values = [300.0]\n[[axis]]\nkey = \"J\"\nvalues = [4e-3]"),
     "plant.J_kgm2: a [platform] base's channels take it from the platform file"),
    (("values = [300.0, 600.0]", "values = [300.0]\n[[axis]]\nkey = \"plant.ch2.ks_Nm_rad\"\nvalues = [1.0]"),
     "plant.ch2.ks_Nm_rad: a [platform] base's channels take it from the platform file"),
    (("values = [300.0, 600.0]", "values = [300.0]\n[[axis]]\nkey = \"scale\"\nvalues = [1.0]"),
     "profile.scale: the base's jack references come from its [platform] cues"),
    (("values = [300.0, 600.0]", "values = [300.0]\n[[axis]]\nkey = \"profile.ch1.delay_s\"\nvalues = [0.1]"),
     "profile.ch1.delay_s: the base's jack references come from its [platform] cues"),
    ((str(PLAT_BASE), str(BASE)), "platform.cue_scale needs a base scenario with a [platform] table"),
    ((str(PLAT_BASE) + '"\n[[axis]]\nkey = "cue_scale"\nvalues = [0.5, 1.0]', str(BASE) + '"'),
     "platform.mass_kg needs a base scenario with a [platform] table"),
    (("key = \"mass\"", "key = \"platform.lead_mm\""), "unknown parameter 'platform.lead_mm'"),
    (("key = \"mass\"", "key = \"platform.ch1.mass_kg\""), "unknown parameter 'platform.ch1.mass_kg'"),
])
def test_bad_platform_sweeps_are_located_errors(tmp_path: Path, edit: tuple[str, str], what: str) -> None:
    """A key the base cannot take is an error at `base`; an unknown one at the axis's key."""
    assert edit[0] in PLAT
    p = _write(tmp_path, PLAT.replace(edit[0], edit[1], 1))
    where = "axis[2].key" if what.startswith("unknown") else "base"
    with pytest.raises(ConfigError, match=f"^{p}: ") as ei:
        spec.load(p)
    assert str(ei.value).startswith(f"{p}: {where}: ") and what in str(ei.value)


def test_cue_scale_needs_a_base_with_cues(tmp_path: Path) -> None:
    """A pose CSV base has no cue fractions to scale: cue_scale is an error there, mass is not."""
    (tmp_path / "pose.csv").write_text("time_s,heave_mm,roll_deg,pitch_deg,yaw_deg\n0,0,0,0,0\n1,10,0,0,0\n")
    text = PLAT_BASE.read_text().split("[platform]")[0].replace("../../", str(REPO) + "/")
    base = tmp_path / "pose_base.toml"
    base.write_text(text + '[platform]\npose_csv = "pose.csv"\n')
    sweep = PLAT.replace(str(PLAT_BASE), str(base))
    _bad_load(tmp_path, sweep, "base",
              "platform.cue_scale needs a base whose [platform] has [[platform.cue]]")
    sw = spec.load(_write(tmp_path, sweep.split("[[axis]]\nkey = \"cue_scale\"")[0]
                          + "[[axis]]\nkey = \"mass\"\nvalues = [400.0]\n"))
    assert sw.keys == ("platform.mass_kg",)


def test_the_platform_file_is_in_the_fingerprint(tmp_path: Path) -> None:
    """Resuming a platform sweep after its platform file changed is refused like any changed input."""
    import shutil

    shutil.copy(REPO / "platform" / "memo.toml", tmp_path / "plat.toml")
    text = PLAT_BASE.read_text().replace("../../", str(REPO) + "/").replace(
        "[platform]\n", '[platform]\nfile = "plat.toml"\n')
    (tmp_path / "base.toml").write_text(text)
    sweep = PLAT.replace(str(PLAT_BASE), str(tmp_path / "base.toml"))
    fp0 = spec.load(_write(tmp_path, sweep)).fingerprint
    assert spec.load(_write(tmp_path, sweep)).fingerprint == fp0
    with (tmp_path / "plat.toml").open("a") as f:
        f.write("\n# a changed file\n")
    assert spec.load(_write(tmp_path, sweep)).fingerprint != fp0


def test_platform_overrides() -> None:
    """cue_scale multiplies every cue's fraction (0.75 where a cue gives none, the cue default); any
    other platform key goes into the [platform] table; the base stays as it was."""
    doc = {"name": "x", "platform": {"cue": [{"dof": "heave", "fraction": 0.5}, {"dof": "pitch"}],
                                     "mass_kg": 100.0}}
    before = copy.deepcopy(doc)
    d = evaluate.apply_platform(doc, {"platform.cue_scale": 2.0, "platform.mass_kg": 450.0,
                                      "platform.k_heave_N_m": 1e4})
    assert [c["fraction"] for c in d["platform"]["cue"]] == [1.0, 1.5]
    assert d["platform"]["mass_kg"] == 450.0 and d["platform"]["k_heave_N_m"] == 1e4
    assert "cue_scale" not in d["platform"] and doc == before
    assert evaluate.apply_platform({"platform": {}}, {"platform.cue_scale": 2.0}) == {"platform": {}}
    over = {"platform.mass_kg": 1.0, "plant.J_kgm2": 2.0, "controller.kp": 3.0, "profile.scale": 4.0,
            "platform.cue_scale": 5.0}
    assert evaluate.platform_over(over) == {"platform.mass_kg": 1.0, "platform.cue_scale": 5.0}
    assert evaluate._groups(over) == ({"plant.J_kgm2": 2.0}, {"controller.kp": 3.0}, {"profile.scale": 4.0})


POSE_HEAD = "time_s,heave_mm,roll_deg,pitch_deg,yaw_deg\n"


def _plat_plan(tmp: Path) -> tuple[spec.Sweep, evaluate.Plan]:
    sw = spec.load(_write(tmp, PLAT))
    return sw, evaluate.Plan(str(sw.base), str(sw.path.parent), tuple(sw.keys), sw.fingerprint)


def test_platform_case_is_the_emitted_scenario(tmp_path: Path) -> None:
    """platform_case: the scenario of the overridden document (mass, cue fractions) and its jack
    references, cached per base and overrides; no overrides: the base itself."""
    from rig.sweep import emit

    _cold_caches()
    sw, plan = _plat_plan(tmp_path)
    b = evaluate.base_of(plan)
    assert b.fast and b is evaluate.base_of(plan)  # a [platform] base takes the C kernel
    over = sw.case(1)  # cue 0.5, 600 kg
    scn, (ref, refd, ref_in) = evaluate.platform_case(b, plan.base, plan.fingerprint, over)
    emit.emit_case(sw, 1, tmp_path / "c1.toml")
    want = scenario.load(tmp_path / "c1.toml")
    assert scn.platform is not None and want.platform is not None
    assert scn.platform.geometry.mass_kg == 600.0 == want.platform.geometry.mass_kg
    assert [c.fraction for c in scn.platform.cue.cues] == [0.25, -0.15]
    assert scn.plant.channels == want.plant.channels
    dt = b.ctrl.dt_s
    assert np.array_equal(ref, scenario.reference_matrix(want, dt))
    assert np.array_equal(refd, scenario.reference_accel_matrix(want, dt))
    assert np.array_equal(ref_in, np.vectorize(closedloop.wire_reference, otypes=[np.float64])(ref))
    again = evaluate.platform_case(b, plan.base, plan.fingerprint, dict(over))
    assert again[0] is scn and again[1][0] is ref  # cached
    fine = evaluate.platform_case(b, plan.base, plan.fingerprint, over, dt / 2)  # a 10 ms controller's
    assert abs(len(fine[1][0]) - 2 * len(ref)) <= 1  # sampled at its own dt, not from the 20 ms cache
    s0, refs0 = evaluate.platform_case(b, plan.base, plan.fingerprint, {})
    assert s0 is b.scn and refs0[0].shape == ref.shape
    assert not np.array_equal(refs0[0], ref)  # the cue scale changed the references


def _same_rows(a: list[dict[str, object]], b: list[dict[str, object]]) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k, v in ra.items():
            w = rb[k]
            nan = isinstance(v, float) and isinstance(w, float) and math.isnan(v) and math.isnan(w)
            assert v == w or nan, (ra["case"], k, v, w)


def test_platform_rows_of_the_kernel_are_the_python_paths(tmp_path: Path, c_build: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernel's rows of a [platform] sweep equal those of simulate_core with the platform's
    loads value for value, and the mass changes the run."""
    from dataclasses import replace

    _cold_caches()
    sw, plan = _plat_plan(tmp_path)
    items = [(i, sw.case(i)) for i in (1, 0)]
    rows_c = evaluate.evaluate_chunk(plan, items)
    assert [r["case"] for r in rows_c] == [1, 0] and [r["status"] for r in rows_c] == ["ok"] * 2
    assert rows_c[0]["R_w"] != rows_c[1]["R_w"]  # 600 kg against 300 kg: the loads changed the run
    slow = replace(evaluate.base_of(plan), fast=False)  # every case through simulate_core
    _cold_caches()
    monkeypatch.setattr(evaluate, "_base", lambda path, fp: slow)
    _same_rows(rows_c, evaluate.evaluate_chunk(plan, items))


# -- the kernel path against the one-case path, value for value ---------------------------------------

def _two_dt_sweep(tmp: Path) -> spec.Sweep:
    """small_wr1 over two controller files, the memo's (20 ms) and the same at 10 ms, and J."""
    memo = (REPO / "controller_c" / "config" / "memo.ini").read_text()
    assert "dt_s = 0.02" in memo
    (tmp / "memo.ini").write_text(memo)
    (tmp / "fast.ini").write_text(memo.replace("dt_s = 0.02", "dt_s = 0.01"))
    return spec.load(_write(tmp, f'name = "dt"\nbase = "{BASE}"\n[[axis]]\nkey = "controller"\n'
                                  'values = ["memo.ini", "fast.ini"]\n[[axis]]\nkey = "J"\n'
                                  'values = [3e-3, 5e-3]\n'))


def test_a_controller_file_with_another_dt_scores_on_its_own_references(tmp_path: Path,
                                                                        c_build: Path) -> None:
    """A swept controller file at 10 ms: the case's references are sampled at 10 ms, as in its emitted
    scenario (they were sampled at the base's 20 ms, so the row was not its emitted case's: R_w
    0.140 against 0.097). Both dt in one chunk: each dt its own kernel batch, rows in the order asked."""
    _cold_caches()
    sw = _two_dt_sweep(tmp_path)
    plan = runner.plan_of(sw)
    order = [3, 0, 2, 1]
    rows = evaluate.evaluate_chunk(plan, sw.cases(order))
    assert [r["case"] for r in rows] == order
    for r in rows:
        _check_row(sw, r, int(r["case"]), tmp_path)  # type: ignore[call-overload]


def test_kernel_rows_equal_the_simulation_path_value_for_value(tmp_path: Path, c_build: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """Two dt, plant, controller and profile keys (cases of different lengths in one batch), failed
    cases among them: the kernel's rows are simulate_core's rows, every column."""
    from dataclasses import replace

    _cold_caches()
    memo = (REPO / "controller_c" / "config" / "memo.ini").read_text()
    (tmp_path / "fast.ini").write_text(memo.replace("dt_s = 0.02", "dt_s = 0.01"))
    (tmp_path / "memo.ini").write_text(memo)
    sw = spec.load(_write(tmp_path, f'name = "k"\nbase = "{BASE}"\n[[axis]]\nkey = "controller"\n'
                                    'values = ["memo.ini", "fast.ini"]\n[[axis]]\nkey = "plant.ch2.J_kgm2"\n'
                                    'values = [3e-3, -1.0]\n[[axis]]\nkey = "controller.ch3.kp"\n'
                                    'values = [0.9]\n'
                                    '[[axis]]\nkey = "profile.scale"\nvalues = [0.5]\n'
                                    '[[axis]]\nkey = "profile.delay_s"\nvalues = [0.0, 0.5]\n'))  # 304 / 329
    plan = runner.plan_of(sw)
    items = sw.cases(list(range(sw.n_cases))[::-1])
    fast = evaluate.evaluate_chunk(plan, items)
    assert [r["status"] for r in fast].count("failed") == 4  # J = -1
    assert len({r["R_w"] for r in fast if r["status"] == "ok"}) >= 3  # the delayed profile may score alike
    slow = replace(evaluate.base_of(plan), fast=False)
    _cold_caches()
    monkeypatch.setattr(evaluate, "_base", lambda path, fp: slow)
    _same_rows(fast, evaluate.evaluate_chunk(plan, items))


@pytest.mark.parametrize("status, reason", [
    (-1, "ConfigError: C law rejected the channel config: "),
    ("load", "PlantError: load term: a channel's J, ks or load left its range"),
    (-99, "ConfigError: C law rejected the channel config: -99"),
])
def test_a_case_the_kernel_rejects_is_a_failed_row_and_the_others_keep_theirs(
        tmp_path: Path, c_build: Path, monkeypatch: pytest.MonkeyPatch, status: object, reason: str) -> None:
    """The C law's own check (a config the INI parser let through) or the platform load term's range:
    that case's row fails with the reason, the chunk's other rows are the rows they have alone."""
    from rig.sweep import kernel

    _cold_caches()
    sw = spec.load(_write(tmp_path, f'name = "r"\nbase = "{BASE}"\n[[axis]]\nkey = "J"\n'
                                    'values = [2e-3, 3e-3, 4e-3]\n'))
    plan = runner.plan_of(sw)
    alone = [evaluate.evaluate_chunk(plan, [(i, sw.case(i))])[0] for i in range(3)]
    code = kernel.ERR_LOAD if status == "load" else int(status)  # type: ignore[call-overload]
    want = reason + kernel.LAW_ERRORS[code] if code in kernel.LAW_ERRORS else reason
    real = kernel.run_batch

    def rejecting(*a: object, **k: object) -> kernel.BatchResult:
        br = real(*a, **k)  # type: ignore[arg-type]
        br.status[1] = code  # the middle case of the batch
        return br

    monkeypatch.setattr(kernel, "run_batch", rejecting)
    rows = evaluate.evaluate_chunk(plan, sw.cases([0, 1, 2]))
    assert rows[1]["status"] == "failed" and rows[1]["reason"] == want and math.isnan(rows[1]["R_w"])
    assert rows[1]["case"] == 1 and rows[1]["plant.J_kgm2"] == 3e-3
    _same_rows([rows[0], rows[2]], [alone[0], alone[2]])


def test_an_axis_table_error_names_the_file_and_the_axis_key(tmp_path: Path) -> None:
    p = _write(tmp_path, _top('[[axis]]\nkey = "J"\nvalues = [1e-3]\nstep = 1\n'))
    with pytest.raises(ConfigError, match=rf"^{p}: axis\[1\]\.step: unknown key \(allowed: "):
        spec.load(p)


def test_two_point_and_log_value_axes(tmp_path: Path) -> None:
    """n = 2 gives both ends; a values axis keeps its log flag (the plot's log scale)."""
    sw = _load_text(tmp_path, _top('[[axis]]\nkey = "J"\nlo = 1e-3\nhi = 4e-3\nn = 2\n'
                                   '[[axis]]\nkey = "ks"\nvalues = [0.1, 1.0]\nlog = true\n'
                                   '[[axis]]\nkey = "f"\nlo = 1e-4\nhi = 1e-2\nn = 2\nlog = true\n'))
    assert sw.axes[0].values == (1e-3, 4e-3) and sw.axes[0].log is False
    assert sw.axes[1].values == (0.1, 1.0) and sw.axes[1].log is True
    assert sw.axes[2].values == pytest.approx((1e-4, 1e-2)) and sw.axes[2].log is True
    assert sw.n_cases == 8


def test_the_fingerprint_covers_each_files_name_and_bytes(tmp_path: Path) -> None:
    """The same text under another name is another sweep (manifest.json's fingerprint: the sweep,
    base and controller files, each by name and content)."""
    text = _top('[[axis]]\nkey = "J"\nvalues = [1e-3]\n')
    a = spec.load(_write(tmp_path, text, "a.toml")).fingerprint
    assert spec.load(_write(tmp_path, text, "b.toml")).fingerprint != a
    assert spec.load(_write(tmp_path, text, "a.toml")).fingerprint == a


def _gated_sweep(tmp: Path, channels: str) -> spec.Sweep:
    """small_wr1 gating ``channels`` at wider bounds (R_w 0.2, R_wdot 2, delay 0.2 s), ch1 made the
    worst (J 1.2e-2: slower, later) and ch4 swept (stiction), with a 1 V limit that saturates;
    ch2's profile late by 0.5 s or not (cases of two lengths in one kernel batch)."""
    text = BASE.read_text().replace('"../controller_c', f'"{REPO}/controller_c')
    for old, new in (("channels = [1, 2, 3, 4]", f"channels = {channels}"),
                     ("R_w_max = 0.1", "R_w_max = 0.2"), ("R_wdot_max = 0.5", "R_wdot_max = 2.0"),
                     ("delay_max_s = 0.06", "delay_max_s = 0.2")):
        assert old in text
        text = text.replace(old, new)
    (tmp / "base.toml").write_text(text)
    return spec.load(_write(tmp, f'name = "g"\nbase = "{tmp / "base.toml"}"\n[[axis]]\n'
                                  'key = "plant.ch1.J_kgm2"\nvalues = [1.2e-2]\n[[axis]]\n'
                                  'key = "controller.v_limit_volt"\nvalues = [1.0, 24.0]\n[[axis]]\n'
                                  'key = "plant.ch4.Ts_Nm"\nvalues = [0.3, 2.0]\n[[axis]]\n'
                                  'key = "profile.ch2.delay_s"\nvalues = [0.0, 0.5]\n'))  # 304 / 329 cycles


def test_a_row_gates_only_the_bases_channels(tmp_path: Path, c_build: Path) -> None:
    """pass, severity and the worst R_w / R_wdot / delay_s are over the gated channels only (ch2, ch3
    here, while ch1 and ch4 score worse); sat_frac and stuck_s over all; every row the same columns."""
    _cold_caches()
    sw = _gated_sweep(tmp_path, "[2, 3]")
    plan = runner.plan_of(sw)
    rows = evaluate.evaluate_chunk(plan, sw.cases(range(sw.n_cases)))
    assert any(r["sat_frac"] > 0 for r in rows) and all(r["stuck_s"] > 0 for r in rows)
    ok = [r for r in rows if r["pass"]]  # the 24 V cases: ch2 and ch3 within the bounds, ch1 not
    assert len(ok) == 4 and all(r["ch1_R_w"] > 0.2 and r["ch1_R_w"] > r["R_w"] for r in ok)
    assert all(r["ch1_R_wdot"] > r["R_wdot"] and r["ch1_delay_s"] > r["delay_s"] for r in ok)
    for r in rows:
        _check_row(sw, r, int(r["case"]), tmp_path)  # type: ignore[call-overload]
        assert set(r) == {"case", *sw.keys, *evaluate.RESULT_COLS}


def test_a_base_that_gates_no_channel_reports_the_worst_of_all(tmp_path: Path, c_build: Path) -> None:
    """[acceptance] channels = []: every case passes (nothing gated); R_w, R_wdot, delay_s and
    severity are over all four channels, as reported."""
    _cold_caches()
    sw = _gated_sweep(tmp_path, "[]")
    plan = runner.plan_of(sw)
    rows = evaluate.evaluate_chunk(plan, sw.cases(range(sw.n_cases)))
    for r in rows:
        assert r["status"] == "ok" and r["pass"] is True
        for m in ("R_w", "R_wdot", "delay_s"):
            assert r[m] == max(r[f"ch{c}_{m}"] for c in range(1, 5))
        scores = [Score(r[f"ch{c}_R_w"], r[f"ch{c}_R_wdot"], r[f"ch{c}_delay_s"], 0, 1, False)
                  for c in range(1, 5)]
        acc = evaluate.base_of(plan).scn.acceptance
        assert r["severity"] == evaluate.severity(scores, acc.bounds, (1, 2, 3, 4)) > 1.0
        assert set(r) == {"case", *sw.keys, *evaluate.RESULT_COLS}
    assert rows[6]["R_w"] == rows[6]["ch4_R_w"] > rows[6]["ch1_R_w"]


def test_the_per_case_inputs_are_cached(tmp_path: Path) -> None:
    """A worker builds a case's controller, references and base once: the same overrides give the
    same objects, and base_of is the base evaluate_chunk runs on."""
    from rig.inputs import ctrlconfig

    _cold_caches()
    base = ctrlconfig.load(REPO / "controller_c" / "config" / "memo.ini")
    over = {"controller.kp": 0.75}
    c1 = evaluate.controller_for(base, str(REPO), over, "fp")
    assert evaluate.controller_for(base, str(REPO), dict(over), "fp") is c1
    sw = spec.load(_write(tmp_path, f'name = "c"\nbase = "{BASE}"\n[[axis]]\nkey = "scale"\n'
                                    'values = [0.5]\n'))
    plan = runner.plan_of(sw)
    b = evaluate.base_of(plan)
    assert b is evaluate._base(plan.base, plan.fingerprint) and b.scn.name == "small_wr1"
    r1 = evaluate._profile(b, plan.base, plan.fingerprint, {"profile.scale": 0.5}, 0.02)
    assert evaluate._profile(b, plan.base, plan.fingerprint, {"profile.scale": 0.5}, 0.02) is r1
    assert r1[0].dtype == r1[1].dtype == r1[2].dtype == np.float64


def test_a_controller_the_parser_rejects_is_a_failed_row_naming_the_key(tmp_path: Path) -> None:
    _cold_caches()
    sw = spec.load(_write(tmp_path, f'name = "z"\nbase = "{BASE}"\n[[axis]]\nkey = "controller.a1"\n'
                                    'values = [0.0]\n[[axis]]\nkey = "controller.a2"\nvalues = [0.0]\n'
                                    '[[axis]]\nkey = "controller.a3"\nvalues = [0.0]\n'))
    row = evaluate.evaluate_chunk(runner.plan_of(sw), sw.cases([0]))[0]
    assert row["status"] == "failed" and row["reason"].startswith("ConfigError: controller:")
    assert "a1 = a2 = a3 = 0 in channel 1 (D(z) has no denominator)" in row["reason"]


def _tmp_base(tmp: Path, src: Path, name: str, edits: tuple[tuple[str, str], ...] = ()) -> Path:
    """A copy of a shipped scenario (its controller path made absolute) with text edits."""
    text = src.read_text().replace('"../controller_c', f'"{REPO}/controller_c').replace(
        '"../../controller_c', f'"{REPO}/controller_c')
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    (tmp / name).write_text(text)
    return tmp / name


@pytest.mark.parametrize("src, edits", [
    # plant faults and the rk4 integrator: simulate_core with the faults, the integrator and the convention
    ("fault_injection.toml", (("ks_Nm_rad = 2.5e-2\n", 'ks_Nm_rad = 2.5e-2\nintegrator = "rk4"\n'),
                              ("channels = [1, 4]\n", 'channels = [1, 4]\nvelocity = "instant"\n'))),
    # the C kernel, scored by the instant convention
    ("small_wr1.toml", (("channels = [1, 2, 3, 4]\n", 'channels = [1, 2, 3, 4]\nvelocity = "instant"\n'),)),
])
def test_a_row_runs_as_its_base_says(tmp_path: Path, c_build: Path, src: str,
                                     edits: tuple[tuple[str, str], ...]) -> None:
    """The base's faults, integrator and velocity convention are the case's: the row is its emitted
    scenario's."""
    _cold_caches()
    base = _tmp_base(tmp_path, REPO / "scenarios" / src, "base.toml", edits)
    sw = spec.load(_write(tmp_path, f'name = "b"\nbase = "{base}"\n[[axis]]\nkey = "J"\nvalues = [3e-3]\n'))
    plan = runner.plan_of(sw)
    assert evaluate.base_of(plan).fast == (src == "small_wr1.toml")
    _check_row(sw, evaluate.evaluate_chunk(plan, sw.cases([0]))[0], 0, tmp_path)


def test_a_changed_base_file_is_a_new_base_in_the_same_process(tmp_path: Path, c_build: Path) -> None:
    """A worker that ran a sweep runs it again after its base file changed (a new fingerprint): the
    rows are of the new file (profile scale 0.25 -> 0.5), not of the cached base or references."""
    _cold_caches()
    base = _tmp_base(tmp_path, BASE, "base.toml")
    text = f'name = "b"\nbase = "{base}"\n[[axis]]\nkey = "J"\nvalues = [3e-3]\n'
    case = [(0, {"plant.J_kgm2": 3e-3})]
    before = evaluate.evaluate_chunk(runner.plan_of(spec.load(_write(tmp_path, text))), case)
    _tmp_base(tmp_path, BASE, "base.toml", (("scale = 0.25", "scale = 0.5"),))
    plan = runner.plan_of(spec.load(_write(tmp_path, text)))
    after = evaluate.evaluate_chunk(plan, case)
    _cold_caches()
    fresh = evaluate.evaluate_chunk(plan, case)
    assert after == fresh and after[0]["R_w"] != before[0]["R_w"]


def test_a_changed_swept_controller_file_is_a_new_controller_in_the_same_process(tmp_path: Path,
                                                                                 c_build: Path) -> None:
    """A worker that ran a sweep over a controller file runs it again after that file changed (kp
    2.5 -> 1.5: a new fingerprint): the row is the new file's, not the cached controller's."""
    _cold_caches()
    memo = (REPO / "controller_c" / "config" / "memo.ini").read_text()
    (tmp_path / "swept.ini").write_text(memo)
    text = f'name = "c"\nbase = "{BASE}"\n[[axis]]\nkey = "controller"\nvalues = ["swept.ini"]\n'
    case = [(0, {"controller": "swept.ini"})]
    before = evaluate.evaluate_chunk(runner.plan_of(spec.load(_write(tmp_path, text))), case)
    assert "kp = 2.5 " in memo
    (tmp_path / "swept.ini").write_text(memo.replace("kp = 2.5 ", "kp = 1.5 "))
    plan = runner.plan_of(spec.load(_write(tmp_path, text)))
    after = evaluate.evaluate_chunk(plan, case)
    _cold_caches()
    assert after == evaluate.evaluate_chunk(plan, case) and after[0]["R_w"] != before[0]["R_w"]


def test_a_platform_case_with_another_dt_and_a_changed_platform_file(tmp_path: Path, c_build: Path) -> None:
    """A [platform] sweep over a 10 ms controller file: its rows are its emitted scenario's; after
    the base's cue changes (a new fingerprint) the same process gives the new file's rows."""
    _cold_caches()
    memo = (REPO / "controller_c" / "config" / "memo.ini").read_text()
    (tmp_path / "fast.ini").write_text(memo.replace("dt_s = 0.02", "dt_s = 0.01"))
    base = _tmp_base(tmp_path, PLAT_BASE, "pbase.toml")
    text = (f'name = "pd"\nbase = "{base}"\n[[axis]]\nkey = "controller"\nvalues = ["fast.ini"]\n'
            '[[axis]]\nkey = "mass"\nvalues = [450.0]\n')
    sw = spec.load(_write(tmp_path, text))
    row = evaluate.evaluate_chunk(runner.plan_of(sw), sw.cases([0]))[0]
    _check_row(sw, row, 0, tmp_path)
    _tmp_base(tmp_path, PLAT_BASE, "pbase.toml", (("fraction = 0.5", "fraction = 0.25"),))
    sw2 = spec.load(_write(tmp_path, text))
    again = evaluate.evaluate_chunk(runner.plan_of(sw2), sw2.cases([0]))[0]
    assert again["R_w"] != row["R_w"]  # the smaller heave moved the result: not the cached references


def test_a_platform_base_without_platform_keys_keeps_its_references_apart(tmp_path: Path,
                                                                          c_build: Path) -> None:
    """A [platform] sweep of controller keys only (platform_case without overrides): two folders
    whose pose CSVs differ have different fingerprints; a copy of a folder (the same files under the
    same names) has the same fingerprint and still runs on its own references, as does a pose that
    changed after its plan was made; a pose changed with its base is a new fingerprint."""
    def pose_sweep(d: Path, heave_mm: float) -> evaluate.Plan:
        d.mkdir(exist_ok=True)
        (d / "pose.csv").write_text(f"{POSE_HEAD}0,0,0,0,0\n1,{heave_mm},0,0,0\n")
        text = PLAT_BASE.read_text().split("[platform]")[0].replace("../../", str(REPO) + "/")
        (d / "base.toml").write_text(text + f'[platform]\npose_csv = "pose.csv"\n# {heave_mm == 40.0}\n')
        return runner.plan_of(spec.load(_write(d, 'name = "q"\nbase = "base.toml"\n[[axis]]\n'
                                                  'key = "controller.kp"\nvalues = [0.9]\n')))

    _cold_caches()
    case = [(0, {"controller.kp": 0.9})]
    a = pose_sweep(tmp_path / "a", 20.0)
    assert pose_sweep(tmp_path / "b", 30.0).fingerprint != a.fingerprint  # only the pose CSVs differ
    b = pose_sweep(tmp_path / "b", 20.0)
    assert b.fingerprint == a.fingerprint  # a copy of a's files
    (tmp_path / "b" / "pose.csv").write_text(f"{POSE_HEAD}0,0,0,0,0\n1,30,0,0,0\n")  # after the plan
    ra, rb = evaluate.evaluate_chunk(a, case)[0], evaluate.evaluate_chunk(b, case)[0]
    c = pose_sweep(tmp_path / "a", 40.0)  # the same folder, a new pose and base text
    assert c.fingerprint != a.fingerprint
    rc = evaluate.evaluate_chunk(c, case)[0]
    assert len({ra["R_w"], rb["R_w"], rc["R_w"]}) == 3
    _cold_caches()
    assert evaluate.evaluate_chunk(c, case)[0] == rc


# -- the fingerprint: every file a case reads (docs/sweeps.md "Output") -------------------------------

CSV_HEAD = "time_s,ch1_rad_s,ch2_rad_s\n"


def _csv_sweep(tmp: Path) -> Path:
    """A sweep over a controller file whose base reads two profile CSVs (the default and ch3's)."""
    memo = (REPO / "controller_c" / "config" / "memo.ini").read_text()
    (tmp / "base.ini").write_text(memo)
    (tmp / "swept.ini").write_text(memo)
    (tmp / "w.csv").write_text(f"{CSV_HEAD}0,0,0\n0.5,2,1\n1,0,0\n")
    (tmp / "w3.csv").write_text(f"{CSV_HEAD}0,0,0\n0.5,1,3\n1,0,0\n")
    (tmp / "base.toml").write_text('name = "csvbase"\ncontroller = "base.ini"\n[profile]\nkind = "csv"\n'
                                   'file = "w.csv"\n[profile.ch3]\nkind = "csv"\nfile = "w3.csv"\n'
                                   'column = 2\n')
    return _write(tmp, 'name = "f"\nbase = "base.toml"\n[[axis]]\nkey = "controller"\n'
                       'values = ["swept.ini"]\n[[axis]]\nkey = "J"\nvalues = [3e-3]\n')


def _pose_sweep(tmp: Path) -> Path:
    """A sweep of a [platform] base whose platform file and pose CSV are in ``tmp``."""
    (tmp / "plat.toml").write_text((REPO / "platform" / "memo.toml").read_text())
    (tmp / "pose.csv").write_text(f"{POSE_HEAD}0,0,0,0,0\n0.5,20,0,1,0\n1,0,0,0,0\n")
    (tmp / "base.ini").write_text((REPO / "controller_c" / "config" / "memo.ini").read_text())
    text = PLAT_BASE.read_text().split("[platform]")[0].replace("../../controller_c/config/memo.ini",
                                                                "base.ini")
    (tmp / "base.toml").write_text(text + '[platform]\nfile = "plat.toml"\npose_csv = "pose.csv"\n')
    return _write(tmp, 'name = "p"\nbase = "base.toml"\n[[axis]]\nkey = "mass"\nvalues = [450.0]\n')


T = TypeVar("T")
_OPENED: list[Path] | None = None  # the files opened while a test records (None: not recording)


def _audit(event: str, args: tuple[object, ...]) -> None:
    if event == "open" and _OPENED is not None and isinstance(args[0], str | Path):
        _OPENED.append(Path(args[0]).resolve())


sys.addaudithook(_audit)  # for the life of the process: records only inside _opened_files


def _opened_files(tmp: Path, fn: Callable[[], T]) -> tuple[T, set[Path]]:
    """fn's result, and the files under ``tmp`` it opened."""
    global _OPENED
    _OPENED = []
    try:
        out = fn()
        return out, {f for f in _OPENED if f.is_relative_to(tmp.resolve())}
    finally:
        _OPENED = None


SHIPPED = sorted(p for p in (REPO / "scenarios").rglob("*.toml") if "sweeps" not in p.parts)


def test_a_scenario_load_records_every_file_it_opens() -> None:
    """Every shipped scenario (all the tables the repository uses: [bus], [drive], [e2e], [realtime],
    [platform] with cues or a pose CSV, CSV profiles, controller events): the files its load opens,
    Python's own aside, are exactly the scenario and Scenario.sources."""
    assert len(SHIPPED) > 40
    kinds = set()
    for path in SHIPPED:
        scn, files = _opened_files(Path("/"), functools.partial(scenario.load, path))
        opened = {f for f in files if f.suffix not in (".py", ".pyc", ".so")}
        assert opened == {path.resolve(), *scn.sources}, path
        assert len(scn.sources) == len(set(scn.sources)) and scn.sources[0] == scn.controller, path
        kinds |= {f.suffix for f in scn.sources}
    assert kinds == {".ini", ".csv", ".toml"}  # controllers, profile or pose CSVs, platform files


@pytest.mark.parametrize("make", [_csv_sweep, _pose_sweep])
def test_the_fingerprint_hashes_every_file_a_sweep_reads(tmp_path: Path, c_build: Path, make: object) -> None:
    """Loading the sweep and running its case opens exactly the files of sw.sources (the sweep, the
    base, its controller and profile CSVs or platform file and pose CSV, the swept controller): a
    new file read that the scenario loader does not record fails here."""
    _cold_caches()
    path = make(tmp_path)  # type: ignore[operator]

    def run() -> spec.Sweep:
        sw = spec.load(path)
        assert evaluate.evaluate_chunk(runner.plan_of(sw), sw.cases([0]))[0]["status"] == "ok"
        return sw

    sw, opened = _opened_files(tmp_path, run)
    assert opened == set(sw.sources) and len(sw.sources) == len(opened) == (6 if make is _csv_sweep else 5)
    assert [name for name, _ in sw.inputs] == [str(f.relative_to(tmp_path.resolve())) for f in sw.sources]
    assert sw.sources[:2] == (path.resolve(), sw.base)


def test_the_default_platform_file_is_a_source(tmp_path: Path) -> None:
    sw = spec.load(_write(tmp_path, f'name = "d"\nbase = "{PLAT_BASE}"\n[[axis]]\nkey = "mass"\n'
                                    'values = [1.0]\n'))
    memo = (REPO / "platform" / "memo.toml").resolve()
    assert memo in sw.sources
    assert dict(sw.inputs)[os.path.relpath(memo, tmp_path.resolve())] == hashlib.sha256(
        memo.read_bytes()).hexdigest()[:16]


@pytest.mark.parametrize("make, edits", [
    (_csv_sweep, ("w.csv", "w3.csv", "base.toml", "base.ini", "swept.ini", "s.toml")),
    (_pose_sweep, ("pose.csv", "plat.toml", "base.toml", "base.ini", "s.toml")),
])
def test_an_edit_to_any_file_a_case_reads_changes_the_fingerprint(tmp_path: Path, make: object,
                                                                   edits: tuple[str, ...]) -> None:
    path = make(tmp_path)  # type: ignore[operator]
    seen = [spec.load(path).fingerprint]
    for name in edits:
        with (tmp_path / name).open("a") as fh:
            fh.write("\n# edited\n" if name.endswith((".toml", ".csv")) else "\n; edited\n")
        seen.append(spec.load(path).fingerprint)
    assert len(set(seen)) == len(seen)


def test_the_fingerprint_names_files_relative_to_the_sweep(tmp_path: Path) -> None:
    """A folder moved whole keeps its fingerprint; a file renamed (same bytes) changes it."""
    (tmp_path / "a").mkdir()
    sw = spec.load(_csv_sweep(tmp_path / "a"))
    (tmp_path / "a").rename(tmp_path / "b")
    assert spec.load(tmp_path / "b" / "s.toml").fingerprint == sw.fingerprint
    d = tmp_path / "b"
    (d / "w.csv").rename(d / "v.csv")
    (d / "base.toml").write_text((d / "base.toml").read_text().replace('"w.csv"', '"v.csv"'))
    (d / "w3.csv").write_text((d / "w3.csv").read_text())
    moved = spec.load(d / "s.toml")
    assert moved.fingerprint != sw.fingerprint
    assert {n for n, _ in moved.inputs} ^ {n for n, _ in sw.inputs} == {"w.csv", "v.csv"}


@pytest.mark.parametrize("make, edited", [(_csv_sweep, "w3.csv"), (_pose_sweep, "pose.csv")])
def test_resume_after_a_csv_edit_is_exit_2(tmp_path: Path, c_build: Path, capsys: pytest.CaptureFixture[str],
                                           make: object, edited: str) -> None:
    """rig sweep --resume over an out folder whose profile or pose CSV changed since: exit 2, naming
    the file, and no row is added (the two inputs' rows never mix)."""
    from rig.cli import main

    path = make(tmp_path)  # type: ignore[operator]
    out = tmp_path / "out"
    args = ["sweep", str(path), "--out", str(out), "--serial", "--quiet", "--no-plots"]
    assert main(args) == 0
    assert main([*args, "--resume"]) == 0  # unchanged: nothing to run again
    rows = (out / "cases.csv").read_text()
    capsys.readouterr()
    with (tmp_path / edited).open("a") as fh:
        fh.write("# edited\n")
    assert main([*args, "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"{out}: --resume: the sweep or the files it reads changed since this run: {edited} (" in err
    assert "Traceback" not in err and (out / "cases.csv").read_text() == rows


def test_resume_of_an_older_manifest_names_no_file(tmp_path: Path) -> None:
    """A manifest without the per-file digests (written before they were kept) is still refused."""
    sw = spec.load(_csv_sweep(tmp_path))
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps({"fingerprint": "0" * 16, "n_cases": sw.n_cases}))
    with pytest.raises(ConfigError, match=r"changed since this run \(fingerprint 0{16} != "):
        runner.run(sw, out, executor="serial", progress=False, resume=True)
    (out / "manifest.json").write_text(json.dumps({**runner._manifest(sw, "done"), "fingerprint": "x"}))
    with pytest.raises(ConfigError, match=r"changed since this run \(fingerprint x != "):
        runner.run(sw, out, executor="serial", progress=False, resume=True)


def test_as_many_cases_as_the_limit_is_a_sweep(tmp_path: Path) -> None:
    n = spec.MAX_CASES
    sw = _load_text(tmp_path, _top(f'samples = {n // 2}\n[[axis]]\nkey = "J"\nvalues = [1e-3, 2e-3]\n'))
    assert sw.n_cases == n  # "more than" the limit is the error (20000000 above)


def test_the_fingerprint_covers_the_base_and_every_controller_file(tmp_path: Path) -> None:
    memo = (REPO / "controller_c" / "config" / "memo.ini").read_text()
    (tmp_path / "base.ini").write_text(memo)
    (tmp_path / "swept.ini").write_text(memo)
    base = _tmp_base(tmp_path, BASE, "base.toml", ((f'"{REPO}/controller_c/config/memo.ini"', '"base.ini"'),))
    text = f'name = "f"\nbase = "{base}"\n[[axis]]\nkey = "controller"\nvalues = ["swept.ini"]\n'
    seen = {spec.load(_write(tmp_path, text)).fingerprint}
    for f, edit in ((base, "\n# the base\n"), (tmp_path / "base.ini", "\n; its controller\n"),
                    (tmp_path / "swept.ini", "\n; a swept controller\n")):
        with f.open("a") as fh:
            fh.write(edit)
        seen.add(spec.load(_write(tmp_path, text)).fingerprint)
    assert len(seen) == 4
