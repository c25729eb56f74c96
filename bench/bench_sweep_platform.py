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
that both see the same load on a shared machine, timed two ways in the same calls: the run_batch
call (the kernel and its Python packing of the inputs; the references, the scoring and the rows are
the same for both), and the C function sim_batch_run alone inside it. It prints the ratio
time-varying / constant of both (the target: <= 2x) and the Python path's cost for scale.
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


class _Timed:
    """sim_batch_run with the time of its last call (the C function alone, inside run_batch)."""

    def __init__(self, fn: object) -> None:
        self.fn, self.last_s = fn, 0.0

    def __call__(self, *args: object) -> object:
        t0 = time.perf_counter()
        out = self.fn(*args)  # type: ignore[operator]
        self.last_s = time.perf_counter() - t0
        return out


def _timed(fn: object, c_fn: _Timed) -> tuple[float, float]:
    """(seconds of one call of fn, of the C function in it)."""
    t0 = time.perf_counter()
    fn()  # type: ignore[operator]
    return time.perf_counter() - t0, c_fn.last_s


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
    lib = kernel.library()
    c_fn = _Timed(lib.sim_batch_run)
    lib.sim_batch_run = c_fn  # run_batch looks it up on the library at each call

    def varying() -> None:
        br = kernel.run_batch(laws, chans, refs_in, dt, platforms=geos)  # type: ignore[arg-type]
        assert not br.status.any()

    def constant() -> None:
        br = kernel.run_batch(laws, consts, refs_in, dt)
        assert not br.status.any()

    # interleaved, so that both see the same load on a shared machine
    t_var = t_const = c_var = c_const = float("inf")
    for _ in range(a.repeat):
        tv, cv = _timed(varying, c_fn)
        tc, cc = _timed(constant, c_fn)
        t_var, c_var, t_const, c_const = min(t_var, tv), min(c_var, cv), min(t_const, tc), min(c_const, cc)
    t_var, t_const, c_var, c_const = (x / n_cases for x in (t_var, t_const, c_var, c_const))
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
    print("  the C function sim_batch_run alone, in the same calls:")
    for what, t in (("time-varying loads:", c_var), ("constant loads:", c_const)):
        print(f"    {what:50s} {t:.6f}  ({t / n * 1e6:.2f} us/cycle)")
    print(f"    ratio time-varying / constant:                     {c_var / c_const:.2f}x  (target <= 2x)")
    if n_py:
        print(f"  time-varying loads, Python sim ({n_py} cases):             {t_py:.4f}  "
              f"({t_py / t_var:.0f}x the C kernel)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
