"""Refit the profiles' design knobs to the memo's Table A1 (docs/scoring.md "The fit").

    python scripts/fit_memo_profiles.py [--velocity interval|instant] [--maxiter 150] [--seed 1]
                                        [--popsize 12] [--x0 KNOBS]

Unknowns: t_fall_s, null_ratio, return_rad_s, stop_s of w_r1 and of w_r2 (rig.inputs.profiles.CueDesign);
the plant is the memo's. Each evaluation runs the 11 A1 rows through the C batch kernel
(rig.sweep.kernel, the controller's own law.c) and scores channel 1 by the chosen convention; the
2 Hz bandwidth bound is a penalty. R_wdot compares with the reference acceleration of the same
convention (rig.score.metrics.scored_reference_accel). Prints the knobs and the 13-row match counts
(Table A2 held out). Minutes on one core; the shipped defaults came from
--velocity interval --maxiter 150 --popsize 10 --seed 7 --x0 0.435,0.209,24.8,0.59,0.483,0.201,2.14,2.23
(the knobs of the fit before), rounded to 4 digits (w_r2's t_fall_s, 0.42105, to 0.4211); it
prints 11 / 10 / 7 unrounded, the rounded knobs give 11 / 10 / 8 (rig memo-tables).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
from scipy.optimize import differential_evolution

from plant_py.model import ChannelParams
from rig.inputs import ctrlconfig, profiles, scenario
from rig.score.metrics import score, scored_reference_accel, scored_signals
from rig.sim import memotables
from rig.sim.closedloop import wire_reference
from rig.sweep.kernel import run_batch

DT = 0.02
BOUNDS = [(0.3, 1.2), (0.2, 1.5), (5.0, 40.0), (0.5, 4.0), (0.3, 1.2), (0.2, 1.5), (2.0, 20.0), (0.5, 4.0)]


def _cases() -> list[tuple[str, float, ChannelParams, ctrlconfig.ChannelConfig, memotables.MemoResult]]:
    out = []
    for _label, name in memotables.ROWS:
        scn = scenario.load(memotables.SCENARIOS / f"{name}.toml")
        ctrl = ctrlconfig.load(scn.controller)
        p = scn.profiles[0]
        assert scn.memo_case is not None
        memo = memotables.MEMO_RESULTS[scn.memo_case]
        out.append((p.kind, p.scale, scn.plant.channels[0], ctrl.channels[0], memo))
    return out


def designs(x: np.ndarray) -> dict[str, profiles.Profile]:
    d1 = replace(profiles.WR1_V1_DESIGN, t_fall_s=x[0], null_ratio=x[1], return_rad_s=x[2], stop_s=x[3])
    d2 = replace(profiles.WR2_V1_DESIGN, t_fall_s=x[4], null_ratio=x[5], return_rad_s=x[6], stop_s=x[7])
    return {k: profiles.from_design(d, kind=k) for k, d in (("wr1", d1), ("wr2", d2))}


def scores(x: np.ndarray, cases: list, velocity: str) -> list:  # type: ignore[type-arg]
    prof = designs(x)
    laws, plants, refs, meta = [], [], [], []
    for i in range(0, len(cases), 4):
        grp = cases[i:i + 4]
        n = max(int(round((prof[c[0]].duration_s + scenario.TAIL_S) / DT)) for c in grp)
        t = np.arange(n) * DT
        r, a = np.zeros((n, 4)), np.zeros((n, 4))
        for c in range(4):
            kind, scale, plant, law, _m = grp[c % len(grp)]
            r[:, c] = prof[kind].scaled(scale).sample(t)
            a[:, c] = prof[kind].scaled(scale).accel(t)
        laws.append([grp[c % len(grp)][3] for c in range(4)])
        plants.append([grp[c % len(grp)][2] for c in range(4)])
        refs.append(np.vectorize(wire_reference)(r))
        meta.append((len(grp), r, a))
    br = run_batch(laws, plants, refs, DT)
    out = []
    for b, (m, r, a) in enumerate(meta):
        n = r.shape[0]
        for c in range(m):
            w, wd = scored_signals(br.w[b, :n, c], br.wdot[b, :n, c], DT, velocity)
            out.append(score(w, r[:, c], wd, scored_reference_accel(r[:, c], a[:, c], DT, velocity), DT))
    return out


def loss(x: np.ndarray, cases: list, velocity: str) -> float:  # type: ignore[type-arg]
    try:
        total = 0.0
        for p in designs(x).values():
            t = profiles.grid(p.duration_s + 1.0, DT)
            total += 1e4 * max(0.0, 0.99 - profiles.energy_fraction_below(p.sample(t), DT, 2.0))
            total += 1e4 * max(0.0, 0.98 - profiles.energy_fraction_below(p.accel(t), DT, 2.0))
        for s, c in zip(scores(x, cases, velocity), cases, strict=True):
            m = c[4]
            ew, ea = ((s.R_w - m.R_w) / 0.01) ** 2, ((s.R_wdot - m.R_wdot) / 0.03) ** 2
            total += ew / (1 + ew / 4) + ea / (1 + ea / 4) + 0.2 * abs(s.delay_s * 1000 - m.delay_ms)
        return total
    except ValueError:  # a knob set with no profile (the cue design has no solution)
        return 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--velocity", choices=("interval", "instant"), default="interval")
    ap.add_argument("--maxiter", type=int, default=150)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--popsize", type=int, default=12)
    ap.add_argument("--x0", default=None, help="8 comma-separated knobs to start from (w_r1 then w_r2)")
    ns = ap.parse_args()
    x0 = None if ns.x0 is None else np.array([float(v) for v in ns.x0.split(",")])
    if x0 is not None and x0.shape != (8,):
        ap.error("--x0 needs 8 comma-separated numbers")
    cases = _cases()
    fit = differential_evolution(loss, BOUNDS, args=(cases[:11], ns.velocity), maxiter=ns.maxiter,
                                 popsize=ns.popsize, seed=ns.seed, tol=1e-6, polish=False, x0=x0)
    names = ("t_fall_s", "null_ratio", "return_rad_s", "stop_s")
    print("w_r1:", {k: round(float(v), 4) for k, v in zip(names, fit.x[:4], strict=True)})
    print("w_r2:", {k: round(float(v), 4) for k, v in zip(names, fit.x[4:], strict=True)})
    ok = [memotables.matches(s, c[4]) for s, c in zip(scores(fit.x, cases, ns.velocity), cases, strict=True)]
    print(f"loss {fit.fun:.2f}; 13 rows: delay equal {sum(o[0] for o in ok)}, R_w within 0.01 "
          f"{sum(o[1] for o in ok)}, R_wdot within 0.03 {sum(o[2] for o in ok)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
