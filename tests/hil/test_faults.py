"""Fault matrix over real vcan (docs/faults.md): each scenario of scenarios/faults/ with the
reaction its file expects ([acceptance.reaction]: fault instant to the 0 V command measured from
the recording, the counters), the healthy channels inside the memo's bounds, the recording
complete, no process left; plus what a scenario file cannot state (the restart, the glitch's
command step)."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import numpy as np
import pytest

from rig.bus.plantserver import PlantServer
from rig.runner import run_scenario
from rig.score.result import ScenarioResult

REPO = Path(__file__).resolve().parents[2]
FAULTS = REPO / "scenarios" / "faults"
pytestmark = pytest.mark.usefixtures("no_strays")


def reaction_passed(res: ScenarioResult) -> None:
    """The scenario's own [acceptance.reaction] (rig.inputs.reaction): the one source of the reaction
    time bound, the channels that must and must not react and the counters."""
    assert res.reaction is not None
    print("\n".join(f"{res.name}: {ln}" for ln in res.reaction.lines))
    assert res.reaction.passed, res.reaction.violations
    for c in res.channels:
        if c.gated:
            assert c.passed, c


def extra_faults_have_their_heartbeat_cause(sup: dict, once: list[int]) -> None:
    """Each channel restarted after each of its faults, and faulted more often than ``once`` only by
    its heartbeat consumer. That consumer runs on wall time (3 s, faults.ini): lock-step waits
    sync_timeout_s for a silent node until it is faulted, so a short silence in plant time can take
    seconds of wall time, and the node's next 1 s heartbeat can come after the consumer's timeout,
    just after the restart. Allowed with its count, never without."""
    faults, hb = sup["channel_faults"], sup["hb_timeouts"]
    assert sup["restarts"] == faults, sup
    for ch in range(len(faults)):
        assert faults[ch] >= once[ch], sup
        assert faults[ch] - once[ch] <= hb[ch], (f"ch{ch + 1}: a fault more than expected without "
                                                 f"a heartbeat timeout", sup)


@pytest.mark.parametrize("name", ["fb_silence_ch2", "fb_drop_ch2"])
def test_feedback_lost_gives_0V_within_3_cycles_then_restarts(vcan: str, tmp_path: Path, name: str,
                                                              plant_server: PlantServer) -> None:
    res = run_scenario(FAULTS / f"{name}.toml", vcan, tmp_path, mode="lockstep", plant_server=plant_server)
    print(res.summary())
    assert res.error is None, res.error
    assert res.data is not None and res.cycles_done == res.cycles_expected
    reaction_passed(res)  # ch2 0 V within 3 cycles of the fault, 1/3/4 not faulted
    assert res.reaction is not None and res.reaction.fault_cycle is not None
    k0 = res.reaction.fault_cycle - 1  # row of the fault's first cycle
    reaction = res.reaction.reactions[2]
    assert reaction is not None
    u = res.data.u_V[:, 1]
    sup = (res.controller_stats or {})["supervision"]
    # what the file cannot say: a restart per fault, and a second fault only with its heartbeat cause
    # (fb_drop_ch2 drops feedback frames only: the node's heartbeats go on, so never a second fault)
    extra_faults_have_their_heartbeat_cause(sup, [0, 1, 0, 0])
    if name == "fb_drop_ch2":
        assert sup["channel_faults"][1] == 1, sup
    # The restart: one more 0 V cycle that sets the count baseline, then commands from a fresh law
    # (no wound-up integral: the first one is kp (n0 (1 + ki dt)) e_w, below 1.5 V per rad/s of e_w).
    first = k0 + reaction + int(np.flatnonzero(u[k0 + reaction:] != 0.0)[0])
    e_w = abs(res.data.w_ref_rad_s[first, 1] - res.data.w_true_rad_s[first, 1])
    assert abs(u[first]) <= 1.5 * e_w + 1.0, u[first - 2:first + 4]


def test_encoder_glitch_is_rejected_not_fed_to_the_law(vcan: str, tmp_path: Path,
                                                       plant_server: PlantServer) -> None:
    res = run_scenario(FAULTS / "glitch_ch2.toml", vcan, tmp_path, mode="lockstep",
                       plant_server=plant_server)
    print(res.summary())
    assert res.error is None, res.error
    assert res.data is not None
    reaction_passed(res)  # fb_rejected on ch2 >= 1, no channel faulted
    assert res.reaction is not None and res.reaction.fault_cycle is not None
    k0 = res.reaction.fault_cycle - 1
    du = np.abs(np.diff(res.data.u_V[k0 - 2:k0 + 4, 1]))
    assert du.max() < 8.0, res.data.u_V[k0 - 2:k0 + 4, 1]  # unprotected: -13.4 V then +19.7 V


@pytest.mark.realtime
def test_drive_command_timeout_torque_off(vcan: str, tmp_path: Path) -> None:
    """The C controller in profile = cia402 (controller_c/config/cia402_watchdog.ini) drives the
    cia402 emulator in real time and is SIGKILLed mid-run: every drive must go torque-off by itself
    with an EMCY, heartbeat 0x8130 (its 0x1016 consumer, 1.5 s of wall time) or RPDO timeout
    0x8250 (0x1400 sub 5, plant time), within its deadline of the controller's last frame. No drive
    may have faulted before the kill (a controller starved for 1.5 s on a loaded machine would)."""
    import signal
    import threading

    import can

    frames: list[tuple[float, int, bytes]] = []
    stop = threading.Event()
    sniff = can.Bus(interface="socketcan", channel=vcan)

    def listen() -> None:  # until stopped AND drained: in the slow VM it may lag seconds behind
        while True:
            m = sniff.recv(0.5)
            if m is not None:
                frames.append((m.timestamp, m.arbitration_id, bytes(m.data)))
            elif stop.is_set():
                return

    killed: list[float] = []

    def kill_at_cycle_50(k: int, procs: object) -> None:
        ctl = getattr(procs, "controller", None)
        if k >= 50 and not killed and ctl is not None and ctl.poll() is None:
            ctl.send_signal(signal.SIGKILL)
            killed.append(k)
            time.sleep(5.0)  # the emulator keeps running: its wall-clock watchdog must fire

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    try:
        res = run_scenario(FAULTS / "drive_cmd_timeout.toml", vcan, tmp_path, mode="realtime",
                           on_cycle=kill_at_cycle_50)
    finally:
        stop.set()
        t.join(120)
        sniff.shutdown()
    assert killed, f"the run ended before cycle 50: {res.error}"
    ctl_ids = {0x77F, 0x080} | {0x201 + i for i in range(4)}  # heartbeat, SYNC, RPDOs
    t_last = max(ts for ts, cid, _ in frames if cid in ctl_ids)
    early = [(cid, d.hex()) for ts, cid, d in frames if 0x81 <= cid <= 0x84 and ts <= t_last]
    assert not early, f"a drive faulted before the controller was killed: {early}"
    for node in range(1, 5):
        emcy = [(ts, struct.unpack_from("<H", d)[0]) for ts, cid, d in frames
                if cid == 0x80 + node and len(d) == 8 and ts > t_last]
        assert emcy, f"node {node}: no EMCY after the controller died"
        ts, code = emcy[0]
        assert code in (0x8130, 0x8250), hex(code)
        late = ts - t_last
        print(f"node {node}: EMCY 0x{code:04X} {late * 1e3:.0f} ms after the controller's last frame")
        assert late <= 1.5 + 1.0, late  # the 1.5 s deadline + the emulator's poll in the ~40x slower VM
