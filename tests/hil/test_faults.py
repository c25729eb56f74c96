"""Fault matrix over real vcan (docs/faults.md): each scenario of scenarios/faults/ with its
reaction measured from the recording (fault instant to the 0 V command), the healthy channels
inside the memo's bounds, the recording complete, no process left."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig.runner import run_scenario

REPO = Path(__file__).resolve().parents[2]
FAULTS = REPO / "scenarios" / "faults"
DT = 0.02
pytestmark = pytest.mark.usefixtures("no_strays")


def _first_zero(u: np.ndarray, start: int) -> int:
    zero = np.flatnonzero(u[start:] == 0.0)
    assert zero.size, "the channel was never commanded 0 V"
    return int(zero[0])


@pytest.mark.parametrize("name", ["fb_silence_ch2", "fb_drop_ch2"])
def test_feedback_lost_gives_0V_within_3_cycles_then_restarts(vcan: str, tmp_path: Path, name: str) -> None:
    res = run_scenario(FAULTS / f"{name}.toml", vcan, tmp_path, mode="lockstep")
    print(res.summary())
    assert res.error is None, res.error
    assert res.data is not None and res.cycles_done == res.cycles_expected
    k0 = int(round(1.0 / DT))  # cycle index of the first missing feedback (plant time 1.0 s)
    u = res.data.u_V[:, 1]
    reaction = _first_zero(u, k0)
    print(f"{name}: 0 V {reaction} cycles ({reaction * DT * 1e3:.0f} ms) after the fault")
    assert 1 <= reaction <= 3
    sup = (res.controller_stats or {})["supervision"]
    assert sup["channel_faults"] == [0, 1, 0, 0] and sup["restarts"] == [0, 1, 0, 0]
    # The restart: one more 0 V cycle that sets the count baseline, then commands from a fresh law
    # (no wound-up integral: the first one is kp (n0 (1 + ki dt)) e_w, below 1.5 V per rad/s of e_w).
    first = k0 + reaction + int(np.flatnonzero(u[k0 + reaction:] != 0.0)[0])
    e_w = abs(res.data.w_ref_rad_s[first, 1] - res.data.w_true_rad_s[first, 1])
    assert abs(u[first]) <= 1.5 * e_w + 1.0, u[first - 2:first + 4]
    for c in res.channels:
        if c.gated:
            assert c.passed, c


def test_encoder_glitch_is_rejected_not_fed_to_the_law(vcan: str, tmp_path: Path) -> None:
    res = run_scenario(FAULTS / "glitch_ch2.toml", vcan, tmp_path, mode="lockstep")
    print(res.summary())
    assert res.error is None, res.error
    assert res.data is not None
    sup = (res.controller_stats or {})["supervision"]
    assert sup["fb_rejected"][1] >= 1 and sup["channel_faults"] == [0, 0, 0, 0]
    k0 = int(round(1.0 / DT))
    du = np.abs(np.diff(res.data.u_V[k0 - 2:k0 + 4, 1]))
    assert du.max() < 8.0, res.data.u_V[k0 - 2:k0 + 4, 1]  # unprotected: -13.4 V then +19.7 V
    for c in res.channels:
        if c.gated:
            assert c.passed, c


@pytest.mark.xfail(strict=True, reason="drive watchdog lands with the CiA 402 branch")
def test_drive_command_timeout_torque_off(vcan: str, tmp_path: Path) -> None:
    """The emulated drive goes torque-off (status bit, EMCY) when commands stop: the controller is
    SIGKILLed mid-run and the plant's feedback must show 0 applied voltage within 3 cycles.
    scenarios/faults/drive_cmd_timeout.toml is left out of the acceptance set until then."""
    from rig.record.mcapfile import read_topics

    res = run_scenario(FAULTS / "drive_cmd_timeout.toml", vcan, tmp_path, mode="realtime")
    topics = read_topics(res.out_dir / "recording.mcap")
    emcy = sum(len(topics.get(f"/ch{n}/emcy", [])) for n in range(1, 5))  # the drives', not the controller's
    assert emcy > 0, "no EMCY from the drive after its command timeout"
