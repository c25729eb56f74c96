"""End-to-end protection over real vcan through the bus fault injector (docs/faults.md
"End-to-end protection"): the gateway flips 2 bits in channel 2's feedback (DLC kept) for 10
cycles from cycle 51.

* without E2E (gw_corrupt_ch2, faults.ini) the corrupted frames reach the controller as samples:
  no E2E error, the plausibility check sees (and rejects) some of them;
* with E2E (gw_corrupt_e2e_ch2, faults_e2e.ini and [e2e] enabled) every corrupted frame fails the
  CRC: e2e_errors on channel 2 equals the frames the gateway corrupted, none reaches the
  plausibility check or the law, and channel 2 reacts as for missing feedback (0 V within
  3 cycles, one fault, a restart); 1, 3, 4 inside the memo's bounds; the emulator saw every
  Command's CRC correct.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig.bus.plantserver import PlantServer
from rig.runner import run_scenario

REPO = Path(__file__).resolve().parents[2]
FAULTS = REPO / "scenarios" / "faults"
DT = 0.02
K0 = 50  # row of cycle 51 (t = 1.0 s): where the fault starts
pytestmark = pytest.mark.usefixtures("no_strays")


def _run(name: str, vcan: str, out: Path, server: PlantServer) -> tuple[object, dict, dict, dict]:
    res = run_scenario(FAULTS / f"{name}.toml", vcan, out, mode="lockstep", plant_server=server)
    print(res.summary())
    assert res.error is None, res.error
    assert res.data is not None and res.cycles_done == res.cycles_expected
    gw = json.loads((res.out_dir / "gateway_stats.json").read_text())
    ctl, plant = res.controller_stats or {}, res.plant_stats or {}
    print(name, "gateway:", gw, "\ncontroller:", {k: ctl.get(k) for k in (
        "e2e_errors", "missing_feedback", "stale_frames", "malformed_frames", "supervision")},
        "\nplant e2e_errors:", plant.get("e2e_errors"))
    return res, gw, ctl, plant


def test_corrupted_feedback_with_and_without_e2e(vcan: str, tmp_path: Path,
                                                 plant_server: PlantServer) -> None:
    _res, gw, ctl, _plant = _run("gw_corrupt_ch2", vcan, tmp_path / "plain", plant_server)
    assert gw["hits"]["corrupt"] == 10, gw
    assert ctl["e2e_errors"] == [0, 0, 0, 0]
    # the corrupted values were taken as samples: some beyond the limits (rejected), the rest fed
    # to the law or stale (a flipped counter); none is missing for a CRC
    assert ctl["supervision"]["fb_rejected"][1] >= 1, ctl["supervision"]

    res, gw, ctl, plant = _run("gw_corrupt_e2e_ch2", vcan, tmp_path / "e2e", plant_server)
    hits = gw["hits"]["corrupt"]
    assert hits == 10, gw
    assert ctl["e2e_errors"] == [0, hits, 0, 0]  # every corrupted frame, before it is decoded
    sup = ctl["supervision"]
    # missing: the corrupted frames, plus the samples the plausibility check rejected after the
    # restart (faults.ini's 500 rad/s² limit against the restarted channel's real acceleration:
    # 2 in the first VM run; not corrupted frames, which never get that far)
    assert ctl["missing_feedback"] == [0, hits + sup["fb_rejected"][1], 0, 0]
    assert sup["fb_rejected"][1] <= 3 and ctl["stale_frames"] == 0 and ctl["malformed_frames"] == 0
    assert sup["channel_faults"] == [0, 1, 0, 0] and sup["restarts"][1] >= 1, sup
    assert plant["e2e_errors"] == [0, 0, 0, 0] and plant["plant_core"] == "python"
    u2 = res.data.u_V[:, 1]
    zero = np.flatnonzero(u2[K0:] == 0.0)
    assert zero.size, "ch2 was never commanded 0 V"
    print(f"e2e: ch2 0 V {zero[0]} cycles ({zero[0] * DT * 1e3:.0f} ms) after the first corrupted frame")
    assert 1 <= zero[0] <= 3
    # the recording's reader drops the same frames: ch2's samples of the window are missing
    assert res.data.fb_missing[K0:K0 + 10, 1].all() and not res.data.fb_missing[:, [0, 2, 3]].any()
    u = res.data.u_V[np.isfinite(res.data.u_V)]
    assert np.abs(u).max() <= 47.0
    for c in res.channels:
        if c.gated:
            assert c.passed, c


def test_e2e_on_without_faults_scores_like_off(vcan: str, tmp_path: Path, plant_server: PlantServer) -> None:
    """nominal_wr1 with E2E on both ends (served emulator, no gateway) equals the run without:
    counts, commands and scores; no E2E error on either side."""
    src = REPO / "scenarios" / "nominal_wr1.toml"
    ini = tmp_path / "memo_e2e.ini"
    base = (REPO / "controller_c" / "config" / "memo.ini").read_text().replace(
        "sync_timeout_s = 0.5", "sync_timeout_s = 5.0")  # a stalled guest must not drop a frame
    (tmp_path / "memo_plain.ini").write_text(base)
    ini.write_text(base.replace("[controller]\n", "[controller]\ne2e = 1\n", 1))
    runs = {}
    variants = (("plain", tmp_path / "memo_plain.ini", ""), ("e2e", ini, "\n[e2e]\nenabled = true\n"))
    for name, cfg, extra in variants:
        lines = [f'controller = "{cfg}"' if ln.startswith("controller =") else ln
                 for ln in src.read_text().splitlines()]
        scn = tmp_path / name / "nominal_wr1.toml"
        scn.parent.mkdir()
        scn.write_text("\n".join(lines) + "\n" + extra)
        res = run_scenario(scn, vcan, tmp_path / name / "runs", plant_server=plant_server)
        assert res.error is None, res.error
        assert res.data is not None and res.cycles_done == res.cycles_expected
        runs[name] = res
    plain, e2e = runs["plain"], runs["e2e"]
    assert (e2e.controller_stats or {})["e2e_errors"] == [0, 0, 0, 0]
    assert (e2e.plant_stats or {})["e2e_errors"] == [0, 0, 0, 0]
    assert (e2e.controller_stats or {})["missing_feedback"] == [0, 0, 0, 0]
    np.testing.assert_array_equal(e2e.data.counts, plain.data.counts)
    np.testing.assert_array_equal(e2e.data.u_V, plain.data.u_V)
    for a, b in zip(plain.channels, e2e.channels, strict=True):
        assert a.score == b.score
