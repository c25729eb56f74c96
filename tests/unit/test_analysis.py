"""rig.analysis against the memo's own claims (§3), first principles, and the law + plant."""

from __future__ import annotations

import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from rig.analysis import (
    LoopController,
    PlantParams,
    analyse,
    analyse_df,
    build_loop,
    friction_df,
    normalise_compensator,
)
from rig.analysis.cli import main as cli_main
from rig.analysis.describing import lambda_max, nyquist_contour, winding_numbers
from rig.analysis.margins import closed_loop_phase
from rig.analysis.model import zoh_plant
from rig.analysis.sweep import Progress, format_table, sweep
from rig.errors import AnalysisError

REPO = Path(__file__).resolve().parents[2]
CFG = REPO / "controller_c" / "config"
NOMINAL = PlantParams()  # J 4e-3, ks 2.5e-2, kT/ra 0.15, f 1.82e-2


def ctl(name: str, channel: int = 1) -> LoopController:
    from rig.inputs.ctrlconfig import load

    return LoopController.from_config(load(CFG / f"{name}.ini"), channel)


# ---------------------------------------------------------------- the memo's claims (docs/reference.md §3)

def test_pi_alone_is_unstable() -> None:
    for J in (2e-3, 4e-3, 6e-3):
        rep = analyse(build_loop(ctl("pi"), NOMINAL.replace(J=J)))
        assert not rep.stable and rep.status == "unstable" and rep.pole_radius > 1.0
        assert rep.bandwidth_hz is None and rep.phase_2hz_deg is None


def test_lead_little_gain_margin_nominal_unstable_at_small_inertia() -> None:
    rep = analyse(build_loop(ctl("lead"), NOMINAL))
    assert rep.stable  # the memo's 1.6 dB: pinned in test_docs_analysis_table_pinned
    small = analyse(build_loop(ctl("lead"), NOMINAL.replace(J=2e-3)))
    assert not small.stable and small.pole_radius > 1.0


def test_second_order_design_meets_spec() -> None:
    rep = analyse(build_loop(ctl("memo"), NOMINAL))
    assert rep.stable
    assert rep.gain_margin_db is not None and rep.gain_margin_db >= 8.0
    assert rep.phase_margin_deg is not None and rep.phase_margin_deg >= 45.0
    # bandwidth (memo: 7 Hz) and phase at 2 Hz (memo: 45 deg): pinned in test_docs_analysis_table_pinned
    # and over the memo's load range it stays stable (Fig. 3.9)
    for J in (2e-3, 4e-3, 6e-3):
        for ks in (0.0, 2e-2, 2.5e-2, 3e-2):
            assert analyse(build_loop(ctl("memo"), NOMINAL.replace(J=J, ks=ks))).stable


def test_ks_misprint_does_not_matter() -> None:
    """docs/reference.md §1: the memo's 2.5e-3 vs 2.5e-2 for ks is not distinguished by the margins."""
    a = analyse(build_loop(ctl("memo"), NOMINAL))
    b = analyse(build_loop(ctl("memo"), NOMINAL.replace(ks=2.5e-3)))
    assert a.gain_margin_db is not None and b.gain_margin_db is not None
    assert abs(a.gain_margin_db - b.gain_margin_db) < 0.1


# ---------------------------------------------------------------- docs/analysis.md §3, as printed

# (config, plant overrides) -> the figures docs/analysis.md §3 prints, at the printed precision:
# (status, pole radius, GM dB, GM Hz, PM deg, PM Hz, 3 dB bandwidth Hz, phase at 2 Hz deg);
# None = not printed for that row. A change in rig.analysis, a config or the nominal plant that
# moves a printed figure fails here: update the doc and this table together.
DOC_TABLE: list[tuple[str, dict[str, float], tuple[object, ...]]] = [
    ("pi", {}, ("unstable", "1.46", None, None, None, None, None, None)),
    ("pi", {"J": 2e-3}, ("unstable", "1.84", None, None, None, None, None, None)),
    ("pi", {"J": 6e-3}, ("unstable", "1.29", None, None, None, None, None, None)),
    ("lead", {}, ("stable", None, "1.62", "7.95", "30.9", "5.98", None, None)),
    ("lead", {"J": 2e-3}, ("unstable", "1.205", None, None, None, None, None, None)),
    ("memo", {}, ("stable", "0.833", "8.06", "7.07", "46.6", "2.55", "6.87", "-47.1")),
    ("memo", {"J": 2e-3}, ("stable", None, "2.5", None, "33", None, None, None)),
    ("memo", {"J": 3e-3}, ("stable", None, "5.7", None, None, None, None, None)),
    ("memo", {"J": 6e-3}, ("stable", None, "11.4", None, "43", None, None, None)),
    ("memo", {"J": 1e-3}, ("unstable", "1.13", None, None, None, None, None, None)),
    ("memo", {"ks": 2.5e-3}, ("stable", None, "8.08", None, None, None, None, None)),
]


def _fmt(x: float | None, like: object) -> object:
    """x printed with as many decimals as the pinned string has (None stays None)."""
    if like is None or x is None:
        return None if like is None else x
    assert isinstance(like, str)
    decimals = len(like.split(".")[1]) if "." in like else 0
    return f"{x:.{decimals}f}"


@pytest.mark.parametrize("name,over,expected", DOC_TABLE,
                         ids=[f"{n}-{'-'.join(f'{k}{v:g}' for k, v in o.items()) or 'nominal'}"
                              for n, o, _ in DOC_TABLE])
def test_docs_analysis_table_pinned(name: str, over: dict[str, float], expected: tuple[object, ...]) -> None:
    rep = analyse(build_loop(ctl(name), NOMINAL.replace(**over)))
    got = (rep.status, rep.pole_radius, rep.gain_margin_db, rep.gain_margin_hz, rep.phase_margin_deg,
           rep.phase_margin_hz, rep.bandwidth_hz, rep.phase_2hz_deg)
    assert got[0] == expected[0]
    assert tuple(_fmt(g, e) for g, e in zip(got[1:], expected[1:], strict=True)) == expected[1:]


def test_docs_analysis_table_printed_as_pinned() -> None:
    """The pinned strings are the ones docs/analysis.md prints (bold or plain)."""
    text = (REPO / "docs" / "analysis.md").read_text().replace("**", "")
    for needle in ("pole radius 1.46 (J = 2e-3: 1.84, J = 6e-3: 1.29)",
                   "GM 1.62 dB at 7.95 Hz, PM 30.9° at 5.98 Hz", "pole radius 1.205",
                   "GM 8.06 dB at 7.07 Hz, PM 46.6° at 2.55 Hz, pole radius 0.833",
                   "bandwidth 6.87 Hz, phase at 2 Hz −47.1°",
                   "GM 2.5 dB / PM 33° at J = 2e-3, 11.4 dB / 43° at J = 6e-3",
                   "unstable at J = 1e-3 (pole radius 1.13)", "(43° at 6e-3)", "GM 8.08 vs 8.06 dB",
                   "5.7 dB at 3e-3",
                   "0.537 for T_S = T_R and 0.498 for the memo's"):
        assert needle in text, needle
    assert f"{lambda_max(0.2, 0.2):.3f}" == "0.537" and f"{lambda_max(0.25, 0.2):.3f}" == "0.498"


# ---------------------------------------------------------------- model

@pytest.mark.parametrize("ks", [0.0, 2.5e-2])
def test_zoh_matches_memo_closed_forms(ks: float) -> None:
    """scipy's ZOH equals the memo's eq. 3.4a (ks > 0, zeta <= 1) and 3.4c (ks = 0)."""
    p = NOMINAL.replace(ks=ks)
    T = 0.02
    num, den = zoh_plant(p, T)
    z = np.exp(1j * np.array([0.05, 0.3, 1.0, 2.5]))
    ours = np.polyval(num, z) / np.polyval(den, z)
    if ks > 0:
        wn = math.sqrt(ks / p.J)
        zeta = p.f / (2 * math.sqrt(ks * p.J))
        assert zeta <= 1
        de, ga = zeta * wn, wn * math.sqrt(1 - zeta ** 2)
        memo = p.kt_ra / (wn ** 2 * p.J) * (
            1 - (z - math.exp(-de * T) * (math.cos(ga * T) - de / ga * math.sin(ga * T))) * (z - 1)
            / (z ** 2 - 2 * z * math.exp(-de * T) * math.cos(ga * T) + math.exp(-2 * de * T)))
    else:
        de = p.f / p.J
        ga = math.exp(-de * T)
        memo = p.kt_ra / (p.J * de ** 2) * (z * (de * T - 1 + ga) + (1 - ga - de * ga * T)) / (
            z ** 2 - (1 + ga) * z + ga)
    np.testing.assert_allclose(ours, memo, rtol=1e-9)


@pytest.mark.parametrize("name", ["memo", "lead", "pi", "memo_nl"])
def test_normalisation_matches_the_controllers(name: str) -> None:
    from rig.inputs.ctrlconfig import load, normalized_dz

    ch = load(CFG / f"{name}.ini").channels[0]
    assert normalise_compensator(ch.a, ch.b) == normalized_dz(ch)


def test_lead_normalisation_lowers_order() -> None:
    (n0, n1, n2), (d1, d2) = normalise_compensator((0, 1.0, -0.33), (0, 0.4, -0.33))
    assert (n0, n1, n2, d1, d2) == (0.4, -0.33, 0.0, -0.33, 0.0)


def test_gain_margin_is_where_stability_is_lost() -> None:
    """Scaling kp by the reported gain margin (just below / above) keeps / loses stability."""
    for name, J in (("memo", 4e-3), ("memo", 2e-3), ("lead", 4e-3), ("memo", 6e-3)):
        c = ctl(name)
        rep = analyse(build_loop(c, NOMINAL.replace(J=J)))
        assert rep.gain_margin_db is not None
        k = 10 ** (rep.gain_margin_db / 20)
        below = build_loop(dataclasses.replace(c, kp=c.kp * k * 0.999), NOMINAL.replace(J=J))
        above = build_loop(dataclasses.replace(c, kp=c.kp * k * 1.001), NOMINAL.replace(J=J))
        assert below.pole_radius() < 1.0 < above.pole_radius()
        # the phase crossover frequency is where the closed-loop poles reach the unit circle
        edge = build_loop(dataclasses.replace(c, kp=c.kp * k), NOMINAL.replace(J=J))
        p = edge.poles()
        on_circle = p[np.argmin(np.abs(np.abs(p) - 1.0))]
        assert abs(abs(np.angle(on_circle)) / (2 * math.pi * 0.02) - rep.gain_margin_hz) < 1e-3


def test_phase_margin_crossing_is_unit_gain() -> None:
    loop = build_loop(ctl("memo"), NOMINAL)
    rep = analyse(loop)
    assert rep.phase_margin_hz is not None and rep.phase_margin_deg is not None
    f = complex(loop.open_loop(np.exp(2j * math.pi * rep.phase_margin_hz * 0.02)))
    assert abs(abs(f) - 1.0) < 1e-9
    assert abs(math.degrees(math.atan2(f.imag, f.real)) + 180.0 - rep.phase_margin_deg) < 1e-6


def test_no_gain_crossover_and_unstable_reporting() -> None:
    tiny = analyse(build_loop(dataclasses.replace(ctl("memo"), kp=0.05), NOMINAL))
    assert tiny.stable and tiny.phase_margin_deg is None
    assert any("no gain crossover" in n for n in tiny.notes)
    assert tiny.gain_margin_db is not None and tiny.gain_margin_db > 30
    bad = analyse(build_loop(ctl("pi"), NOMINAL))
    assert bad.status == "unstable" and any("not stable" in n for n in bad.notes)


def test_several_crossings_pick_the_critical_one() -> None:
    """Compensators (found by a random search) with three gain or three phase crossovers."""
    three_gain = LoopController(a=(1.0, 1.7465, 0.7625), b=(0.5122, -0.2485, -0.1807))
    rep = analyse(build_loop(three_gain, NOMINAL))
    assert rep.stable and len(rep.gain_crossings) == 3
    assert rep.phase_margin_deg is not None
    assert abs(rep.phase_margin_deg) == min(abs(x.phase_deg) for x in rep.gain_crossings)
    three_phase = LoopController(a=(1.0, -0.2994, -0.332), b=(0.0641, 0.011, -0.0712))
    loop = build_loop(three_phase, NOMINAL)
    rep = analyse(loop)
    assert rep.stable and len(rep.phase_crossings) == 3
    assert rep.gain_margin_db == min(x.value_db for x in rep.phase_crossings if x.value_db > 0)
    k = 10 ** (rep.gain_margin_db / 20)
    for factor, stable in ((0.999, True), (1.001, False)):
        scaled = build_loop(dataclasses.replace(three_phase, kp=three_phase.kp * k * factor), NOMINAL)
        assert (scaled.pole_radius() < 1.0) == stable


def test_closed_loop_phase_continuous_from_dc() -> None:
    loop = build_loop(ctl("memo"), NOMINAL)
    assert closed_loop_phase(loop, 0.01) == pytest.approx(0.0, abs=1.0)
    assert closed_loop_phase(loop, 30.0) is None  # above Nyquist


# ---------------------------------------------------------------- bad input

@pytest.mark.parametrize("kw", [{"J": 0.0}, {"J": -1e-3}, {"J": math.nan}, {"ks": math.inf},
                                {"kt_ra": 0.0}, {"f": -1.0}])
def test_bad_plant(kw: dict[str, float]) -> None:
    with pytest.raises(AnalysisError):
        NOMINAL.replace(**kw)


def test_bad_compensator() -> None:
    with pytest.raises(AnalysisError, match="a1 = a2 = a3 = 0"):
        LoopController(a=(0.0, 0.0, 0.0))
    with pytest.raises(AnalysisError, match="not causal"):
        LoopController(a=(0.0, 1.0, 0.0), b=(1.0, 0.0, 0.0))
    with pytest.raises(AnalysisError):
        LoopController(b=(math.nan, 0.0, 0.0))
    with pytest.raises(AnalysisError):
        LoopController(dt=0.0)


def test_cli_bad_input_exit_2_no_traceback(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert cli_main(["--J", "0"]) == 2
    err = capsys.readouterr().err
    assert "J" in err and "Traceback" not in err
    assert cli_main(["--J", "nan"]) == 2
    assert "not finite" in capsys.readouterr().err
    bad = tmp_path / "bad.ini"
    bad.write_text("[channel]\na1 = 0\na2 = 0\na3 = 0\n")
    assert cli_main(["--config", str(bad)]) == 2
    assert "a1 = a2 = a3 = 0" in capsys.readouterr().err
    assert cli_main(["--config", str(tmp_path / "missing.ini")]) == 2
    assert cli_main(["--sweep", "--J-grid", "-1", "1e-2", "3", "--json"]) == 2


# ---------------------------------------------------------------- describing function

def _df_by_simulation(lam: float, cycles: int = 30, n: int = 4000) -> complex:
    """Fundamental of w for J w' = sin t - lam sgn(w) (J = w = T = 1), over the frictionless one."""
    h = 2 * math.pi / n
    w = -1.0  # frictionless steady state at t = 0 is w = -cos t
    out = np.empty(n)
    t = 0.0
    for c in range(cycles):
        for i in range(n):
            drive = math.sin(t + 0.5 * h)
            fr = lam * (1.0 if w > 0 else -1.0 if w < 0 else (1.0 if drive > 0 else -1.0))
            w_new = w + h * (drive - fr)
            if w != 0.0 and (w_new > 0) != (w > 0):  # reversal inside the step: sticks if |drive| < lam
                w_new = 0.0 if abs(drive) <= lam else w_new
            w = w_new
            t += h
            if c == cycles - 1:
                out[i] = w
    tt = (np.arange(n) + 1) * h
    w1 = 2 / n * np.sum(out * np.exp(-1j * tt))  # complex amplitude of the fundamental
    w1_free = 2 / n * np.sum(-np.cos(tt) * np.exp(-1j * tt))
    return complex(w1 / w1_free)


@pytest.mark.parametrize("lam", [0.1, 0.3, 0.45])
def test_friction_df_matches_simulation(lam: float) -> None:
    assert abs(complex(friction_df(lam)) - _df_by_simulation(lam)) < 0.01


def test_df_limits() -> None:
    assert complex(friction_df(0.0)) == 1.0
    assert lambda_max(0.2, 0.2) == pytest.approx(1 / math.sqrt(1 + math.pi ** 2 / 4))
    assert lambda_max(0.25, 0.2) < lambda_max(0.2, 0.2)
    with pytest.raises(AnalysisError):
        friction_df(0.8)


def test_df_memo_design_no_limit_cycle_lead_small_inertia_has_one() -> None:
    for J in (2e-3, 4e-3, 6e-3):
        rep = analyse_df(build_loop(ctl("memo"), NOMINAL.replace(J=J)))
        assert not rep.limit_cycles and "no intersection" in rep.note
    lead = analyse_df(build_loop(ctl("lead"), NOMINAL.replace(J=2e-3)))
    assert len(lead.limit_cycles) == 1
    lc = lead.limit_cycles[0]
    assert 5 < lc.freq_hz < 15 and 0 < lc.lam <= lead.lambda_max and lc.velocity_amplitude_rad_s > 0


def test_df_contour_agrees_with_z_domain_stability() -> None:
    """The continuous approximation's encirclement of -1 matches the exact z-domain verdict."""
    for name in ("memo", "lead", "pi"):
        for J in (1e-3, 2e-3, 4e-3, 8e-3):
            loop = build_loop(ctl(name), NOMINAL.replace(J=J))
            contour = nyquist_contour(loop)
            assert contour is not None
            enclosed = winding_numbers(contour, [-1.0])[0] != 0
            assert enclosed == (loop.pole_radius() > 1.0), (name, J)


# ---------------------------------------------------------------- sweep

def test_sweep_table_and_progress() -> None:
    buf = io.StringIO()
    res = sweep(ctl("memo"), NOMINAL, [1e-3, 4e-3], [0.0, 2.5e-2], stream=buf)
    assert res.stable_grid().tolist() == [[False, False], [True, True]]
    table = format_table(res)
    assert "UNST" in table and "8.1/" in table
    assert buf.getvalue() == ""  # finished well under a second: no bar
    bar = Progress(4, stream=buf, delay_s=0.0)
    bar.update(2)
    bar.close()
    assert "2/4" in buf.getvalue()


# ---------------------------------------------------------------- CLI

def test_cli_json_and_pngs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli_main(["--compare", str(CFG / "lead.ini"), "--sweep", "--J-grid", "2e-3", "6e-3", "3",
                   "--ks-grid", "0", "3e-2", "2", "--out", str(tmp_path), "--json", "--step", "1",
                   "--step-samples", "5"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    memo, lead = out["configs"]
    assert memo["report"]["stable"] and memo["report"]["gain_margin_db"] > 8
    assert lead["report"]["gain_margin_db"] < 3
    assert memo["describing_function"]["limit_cycles"] == []
    assert len(out["sweep"]["points"]) == 6
    assert out["step"]["w_encoder"][:2] == [0.0, 0.0]
    for f in ("nyquist", "closed_loop", "describing_function", "sweep"):
        assert (tmp_path / f"analysis_{f}.png").stat().st_size > 10000
    assert json.loads((tmp_path / "analysis.json").read_text())["channel"] == 1


def test_cli_scenario_plant(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "s.toml"
    sc.write_text("[plant]\nJ_kgm2 = 2e-3\nks_Nm_rad = 0.0\n")
    assert cli_main(["--scenario", str(sc), "--config", str(CFG / "lead.ini"), "--no-df", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["plant"]["J"] == 2e-3 and rep["configs"][0]["report"]["status"] == "unstable"
    assert cli_main(["--scenario", str(sc), "--J", "6e-3", "--no-df"]) == 0
    assert "J=0.006" in capsys.readouterr().out
