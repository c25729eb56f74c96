"""Real-time soak (not CI): one long real-time run with latency histograms, RSS of the plant and the
controller at start and end, and the missed commands (target: none). docs/realtime.md.

    python -m rig.bus.vm --timeout-s 1500 -- python scripts/soak_rt.py [--minutes 10]

Writes the run folder under runs/soak_rt/ with latency_hist.png and soak.json beside the usual
recording and summary; prints the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from rig.bus.canif import bring_up_vcan  # noqa: E402
from rig.bus.execute import Processes  # noqa: E402
from rig.inputs.case import load_case  # noqa: E402
from rig.record.canlog import read_canlog  # noqa: E402
from rig.runner import run_case  # noqa: E402
from rig.score.latency import chain_arrays, sync_lateness_ns  # noqa: E402


def rss_kb(pid: int) -> int | None:
    try:
        for ln in Path(f"/proc/{pid}/status").read_text().splitlines():
            if ln.startswith("VmRSS:"):
                return int(ln.split()[1])
    except OSError:
        return None
    return None


class RssProbe:
    """on_cycle hook: RSS of plant and controller at the first cycle and at the latest one."""

    def __init__(self) -> None:
        self.first: dict[str, int | None] = {}
        self.last: dict[str, int | None] = {}
        self.cycle = 0

    def __call__(self, k: int, procs: Processes) -> None:
        if k <= self.cycle:
            return
        self.cycle = k
        now = {name: rss_kb(p.pid) if p is not None and p.poll() is None else None
               for name, p in (("plant", procs.plant), ("controller", procs.controller))}
        if not self.first and k >= 10:
            self.first = now
        if all(v is not None for v in now.values()):
            self.last = now


def histograms(canlog: Path, node_ids: tuple[int, ...], dt_s: float, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = chain_arrays(read_canlog(canlog), node_ids)
    fig, axs = plt.subplots(1, 3, figsize=(15, 4))
    series = [("SYNC -> feedback", a.feedback), ("SYNC -> command", a.command)]
    for ax, (title, arr) in zip(axs[:2], series, strict=True):
        for c in range(arr.shape[1]):
            v = arr[:, c][np.isfinite(arr[:, c])] / 1e6
            ax.hist(v, bins=100, histtype="step", log=True, label=f"ch{c + 1}")
        ax.set(title=title, xlabel="ms", ylabel="cycles")
        ax.legend()
    axs[2].hist(sync_lateness_ns(a.sync_t_ns, dt_s) / 1e6, bins=100, log=True)
    axs[2].set(title="SYNC lateness (vs the best-placed SYNC)", xlabel="ms", ylabel="cycles")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def soak_scenario(src: Path, minutes: float, tmp: Path) -> Path:
    """The scenario with duration_s = minutes (its controller path made absolute)."""
    text = src.read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith(("duration_s", "controller", "name"))]
    ctrl_line = next(ln for ln in text.splitlines() if ln.startswith("controller"))
    ctrl = ctrl_line.split("=", 1)[1].strip().strip('"')
    head = [f'name = "soak_{src.stem}"', f"duration_s = {minutes * 60.0}",
            f'controller = "{(src.parent / ctrl).resolve()}"']
    out = tmp / f"soak_{src.stem}.toml"
    out.write_text("\n".join(head + lines) + "\n")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--scenario", type=Path, default=REPO / "scenarios" / "realtime_wr1.toml")
    ap.add_argument("--interface", default="vcan0")
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "soak_rt")
    ns = ap.parse_args()
    bring_up_vcan(ns.interface)
    with tempfile.TemporaryDirectory() as tmp:
        case = load_case(soak_scenario(ns.scenario, ns.minutes, Path(tmp)))
        probe = RssProbe()
        res = run_case(case, ns.interface, ns.out, on_cycle=probe)
    lat: dict[str, Any] = res.latency or {"channels": []}
    histograms(res.out_dir / "recording.canlog", case.node_ids, case.dt_s, res.out_dir / "latency_hist.png")
    missed = [c["command_missing"] + c["command_late"] for c in lat["channels"]]
    soak = {"minutes": ns.minutes, "cycles": res.cycles_done, "rss_kb_start": probe.first,
            "rss_kb_end": probe.last, "missed_commands": missed,
            "plant_missing_commands": (res.plant_stats or {}).get("missing_commands"),
            "latency": lat, "passed": res.passed, "error": res.error}
    (res.out_dir / "soak.json").write_text(json.dumps(soak, indent=2) + "\n")
    print(f"soak {ns.minutes} min: {res.cycles_done} cycles, {'PASS' if res.passed else 'FAIL'}; "
          "RSS kB start "
          f"{probe.first} end {probe.last}; missed commands per channel {missed}; plant missing commands "
          f"{soak['plant_missing_commands']}")
    for c in lat["channels"]:
        print(f"  ch{c['channel']}: SYNC->feedback us {c['sync_to_feedback_us']}, SYNC->command us "
              f"{c['sync_to_command_us']}, feedback late/missing "
              f"{c['feedback_late']}/{c['feedback_missing']}")
    print(f"  SYNC lateness us {lat.get('sync_lateness_us')}, late SYNCs {lat.get('late_syncs')}")
    print(f"  histograms: {res.out_dir / 'latency_hist.png'}")
    return 0 if res.passed and not any(missed) else 1


if __name__ == "__main__":
    raise SystemExit(main())
