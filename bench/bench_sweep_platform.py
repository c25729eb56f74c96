"""rig sweep's cost per case with the platform's time-varying loads against constant loads, side by side.

    python bench/bench_sweep_platform.py [--cases 25] [--repeat 5] [--python-cases 2]

The cases are scenarios/sweeps/platform_heave_pitch.toml's first N, each on the same controller,
references and plant channels:
* time-varying, C kernel: rig.sweep.kernel.run_batch with the cases' platforms (the platform's load
  term, plant_c/platload.c, at every step: the path a [platform] sweep takes);
* constant, C kernel: the same call with the neutral pose's loads held constant (dJ, dks added to
  the channels, no term), the path a sweep without [platform] takes;
* time-varying, Python: rig.sim.closedloop.simulate_core with plant_py.platload (the one-case path
  the kernel equals), on the first --python-cases cases only (it is ~50x slower).
Each C figure is the best of --repeat calls over all N cases, the two paths' calls interleaved so
that both see the same load on a shared machine (one run_batch call: the kernel and its Python
packing of the inputs; the references, the scoring and the rows are the same for both). It prints
the ratio time-varying / constant in C (the issue's target: <= 2x) and the Python path's cost for
scale.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from plant_py import platform as pf  # noqa: E402
from rig.sim import closedloop  # noqa: E402
from rig.sweep import evaluate, kernel, spec  # noqa: E402

SWEEP = REPO / "scenarios" / "sweeps" / "platform_heave_pitch.toml"


def _best(fn: object, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=25)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--python-cases", type=int, default=2)
    a = ap.parse_args(argv)
    sw = spec.load(SWEEP)
    plan = evaluate.Plan(str(sw.base), str(sw.path.parent), tuple(sw.keys), sw.fingerprint)
    n_cases = min(a.cases, sw.n_cases)
    b = evaluate.base_of(plan)  # the bench measures the sweep's own cases
    prepared = [evaluate.platform_case(b, plan.base, plan.fingerprint, evaluate.platform_over(sw.case(i)))
                for i in range(n_cases)]
    geos = [scn.plant.platform for scn, _ in prepared]
    assert all(g is not None for g in geos)
    chans = [scn.plant.channels for scn, _ in prepared]
    consts = []
    for g, ch in zip(geos, chans, strict=True):
        assert g is not None
        ld = pf.jack_loads(g, np.zeros(4))
        consts.append([replace(p, J_kgm2=p.J_kgm2 + ld.M_kgm2[i, i],
                               ks_Nm_rad=p.ks_Nm_rad + ld.K_Nm_rad[i, i]) for i, p in enumerate(ch)])
    laws = [b.ctrl.channels] * n_cases
    refs_in = [r[2] for _, r in prepared]
    dt = b.ctrl.dt_s
    kernel.run_batch(laws[:1], chans[:1], refs_in[:1], dt, platforms=geos[:1])  # load the library once

    def varying() -> None:
        br = kernel.run_batch(laws, chans, refs_in, dt, platforms=geos)  # type: ignore[arg-type]
        assert not br.status.any()

    def constant() -> None:
        br = kernel.run_batch(laws, consts, refs_in, dt)
        assert not br.status.any()

    # interleaved, so that both see the same load on a shared machine
    t_var = t_const = float("inf")
    for _ in range(a.repeat):
        t_var = min(t_var, _best(varying, 1))
        t_const = min(t_const, _best(constant, 1))
    t_var, t_const = t_var / n_cases, t_const / n_cases
    n_py = min(a.python_cases, n_cases)
    t0 = time.perf_counter()
    for (scn, refs), ch in list(zip(prepared, chans, strict=True))[:n_py]:
        closedloop.simulate_core(b.ctrl, ch, refs[0], refs[1], platform=scn.plant.platform)
    t_py = (time.perf_counter() - t0) / max(n_py, 1)
    n = prepared[0][1][0].shape[0]
    print(f"{n_cases} cases of {SWEEP.name}, {n} cycles each; seconds per case "
          f"(C: best of {a.repeat} batch calls):")
    print(f"  time-varying loads, C kernel (plant_c/platload.c):   {t_var:.6f}  "
          f"({t_var / n * 1e6:.2f} us/cycle)")
    print(f"  constant loads, C kernel:                            {t_const:.6f}  "
          f"({t_const / n * 1e6:.2f} us/cycle)")
    print(f"  ratio time-varying / constant (C):                   {t_var / t_const:.2f}x  (target <= 2x)")
    if n_py:
        print(f"  time-varying loads, Python sim ({n_py} cases):             {t_py:.4f}  "
              f"({t_py / t_var:.0f}x the C kernel)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
