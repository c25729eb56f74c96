"""Real-time options: the scenario's [realtime] table, the plant's --rt and the C programs' --rt
(controller_c/src/rt.c, run through the fake CAN socket of test_controller_cli)."""

from __future__ import annotations

import contextlib
import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from plant_py import rt
from plant_py.errors import PlantError
from rig.bus.plan import plan_case
from rig.errors import ConfigError
from rig.inputs.case import load_case
from rig.inputs.realtime import DEFAULT, load_realtime
from tests.unit.test_controller_cli import FakeBus, _boot, _cfg

REPO = Path(__file__).resolve().parents[2]


def test_table_defaults_and_per_process_overrides() -> None:
    o = load_realtime({"priority": 70, "gc": "freeze", "plant": {"cpu": 1, "priority": 75},
                       "host": {"priority": 0}}, "s.toml")
    assert o is not None
    assert o.spec("controller") == "fifo=70,mlock"
    assert o.spec("plant") == "fifo=75,cpu=1,gc=freeze"  # the plant is not locked by default
    assert o.spec("host") == "mlock"
    assert load_realtime(None, "s.toml") is None
    off = load_realtime({"priority": 0, "mlock": False, "gc": "on"}, "s.toml")
    assert off is not None and off.args("plant") == [] and off.args("controller") == []
    demanded = load_realtime({"demand": True}, "s.toml")
    assert demanded is not None and demanded.spec("host") == "fifo=80,mlock,demand"
    assert DEFAULT.spec("plant") == "fifo=80,gc=off"
    locked = load_realtime({"plant": {"mlock": True}}, "s.toml")
    assert locked is not None and locked.spec("plant") == "fifo=80,mlock,gc=off"


@pytest.mark.parametrize("doc, msg", [
    ({"priority": 100}, "realtime.priority: must be an integer 0..99"),
    ({"priority": -1}, "realtime.priority: must be an integer 0..99"),
    ({"priority": True}, "realtime.priority"),
    ({"plant": {"cpu": -1}}, "realtime.plant.cpu: must be an integer 0..1023"),
    ({"plant": {"cpu": 1.5}}, "realtime.plant.cpu"),
    ({"gc": "sometimes"}, "realtime.gc: must be one of on, freeze, off"),
    ({"mlock": "yes"}, "realtime.mlock: must be true or false"),
    ({"affinity": 1}, "realtime.affinity: unknown key"),
    ({"plant": {"nice": 1}}, "realtime.plant.nice: unknown key"),
    ("fast", "realtime: must be a table"),
])
def test_bad_table_is_a_located_error(doc: object, msg: str) -> None:
    with pytest.raises(ConfigError, match="s.toml: " + msg.replace(".", r"\.")):
        load_realtime(doc, "s.toml")


def test_realtime_runs_get_rt_and_lockstep_runs_do_not(tmp_path: Path) -> None:
    rtc = load_case(REPO / "scenarios" / "realtime_wr1.toml")
    p = plan_case(rtc, "vcan0", tmp_path)
    assert p.controller_cmd()[-2] == "--rt" and p.plant_cmd()[-2] == "--rt" and p.host_cmd()[-2] == "--rt"
    lock = plan_case(rtc, "vcan0", tmp_path, mode="lockstep")
    assert "--rt" not in lock.controller_cmd() + lock.plant_cmd() + lock.host_cmd()
    nominal = plan_case(load_case(REPO / "scenarios" / "nominal_wr1.toml"), "vcan0", tmp_path)
    assert "--rt" not in nominal.controller_cmd() + nominal.plant_cmd() + nominal.host_cmd()


@pytest.mark.parametrize("spec, want", [
    ("off", rt.RtOptions()),
    ("fifo=80!,mlock,cpu=1,gc=off", rt.RtOptions(80, True, 1, "off", frozenset({"fifo"}))),
    ("mlock,demand", rt.RtOptions(0, True, None, "on", frozenset({"fifo", "mlock", "cpu", "gc"}))),
])
def test_plant_spec(spec: str, want: rt.RtOptions) -> None:
    assert rt.parse(spec) == want


@pytest.mark.parametrize("spec", ["fifo=0", "fifo=100", "fifo=x", "cpu=-1", "cpu=1024", "gc=maybe",
                                  "mlockall", "fifo", ""])
def test_plant_bad_spec_exits_2(spec: str) -> None:
    if spec:
        with pytest.raises(PlantError, match="--rt: "):
            rt.parse(spec)
    r = subprocess.run([sys.executable, "-m", "plant_py", "--interface", "vcan0", "--rt", spec or "fifo=,"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "argument --rt: --rt: " in r.stderr, r.stderr


def test_plant_missing_cpu_is_said_once_or_demanded(capsys: pytest.CaptureFixture[str]) -> None:
    st, err = rt.apply(rt.parse("cpu=1000"))
    assert err is None and st.cpu is None
    out = capsys.readouterr().err
    assert out.count("\n") == 1 and "could not get CPU affinity 1000 (CPU 1000 does not exist" in out
    assert "going on without" in out
    st, err = rt.apply(rt.parse("cpu=1000!"))
    assert err is not None and "demanded but could not get: CPU affinity 1000" in err
    assert st.as_dict()["missing"].startswith("CPU affinity 1000")


# --- the C programs -------------------------------------------------------------------------------

@pytest.mark.parametrize("spec, msg", [
    ("fifo=0", "--rt: fifo: SCHED_FIFO priority must be an integer 1..99, got '0'"),
    ("fifo=100", "--rt: fifo: SCHED_FIFO priority must be an integer 1..99, got '100'"),
    ("cpu=1024", "--rt: cpu: a CPU number 0..1023 expected, got '1024'"),
    ("cpu=", "--rt: cpu: a CPU number 0..1023 expected, got ''"),
    ("mlock,,fifo=3", "--rt: empty or overlong item in the list"),
    ("gc=off", "--rt: unknown item 'gc=off'"),
])
def test_c_bad_spec_exits_2(c_build: Path, tmp_path: Path, spec: str, msg: str) -> None:
    memo = str(REPO / "controller_c" / "config" / "memo.ini")
    ctl = subprocess.run([str(c_build / "actuator_controller"), "--config", memo, "--interface", "vcan0",
                          "--rt", spec], capture_output=True, text=True, timeout=20)
    assert ctl.returncode == 2 and ctl.stderr.startswith("actuator_controller: " + msg), ctl.stderr
    refs = tmp_path / "refs.bin"
    refs.write_bytes(b"RIGREFS1" + struct.pack("<II", 0, 4))
    host = subprocess.run([str(c_build / "rig_host"), "--interface", "vcan0", "--canlog", str(tmp_path / "o"),
                           "--refs", str(refs), "--rt", spec], capture_output=True, text=True, timeout=20)
    assert host.returncode == 2 and host.stderr.startswith("rig_host: " + msg), host.stderr


def _realtime_run(bus: FakeBus) -> None:
    """Answer every SYNC with feedback and references until the controller closes the bus (its
    timing is not asserted here: the machine may be loaded)."""
    _boot(bus)
    assert bus.conn is not None
    while True:
        try:
            raw = bus.conn.recv(64)
        except OSError:
            return
        if not raw:
            return
        can_id, _dlc, data = struct.unpack("<IB3x8s", raw)
        if can_id == 0x080:
            with contextlib.suppress(OSError):
                for ch in range(4):
                    bus.send(0x181 + ch, struct.pack("<iHB", 0, 0, data[0]))
                    bus.send(0x681 + ch, struct.pack("<iB", 0, data[0]))


def test_c_controller_gets_what_it_asks(c_build: Path, tmp_path: Path) -> None:
    bus = FakeBus(c_build, tmp_path, _cfg(), "--mode", "realtime", "--cycles", "5", "--rt",
                  "fifo=10,mlock,cpu=0")
    _realtime_run(bus)
    rc, out, err = bus.finish()
    got = json.loads(out)["rt"]
    assert rc == 0, err
    if got["missing"]:  # not root: said once, and the run went on
        assert err.count("real time: could not get") == 1
    else:
        assert (got["fifo"], got["mlock"], got["cpu"]) == (10, True, 0)
        assert "real time" not in err


def test_c_controller_missing_cpu_requested_goes_on(c_build: Path, tmp_path: Path) -> None:
    bus = FakeBus(c_build, tmp_path, _cfg(), "--mode", "realtime", "--cycles", "5", "--rt", "cpu=1000")
    _realtime_run(bus)
    rc, out, err = bus.finish()
    assert rc == 0, err
    assert err.count("\n") == 1
    assert ("actuator_controller: real time: could not get CPU affinity 1000 (CPU 1000 does not exist or "
            "is not available; available: ") in err and "going on without" in err
    assert json.loads(out)["rt"]["cpu"] == -1


def test_c_controller_missing_cpu_demanded_exits_2(c_build: Path, tmp_path: Path) -> None:
    bus = FakeBus(c_build, tmp_path, _cfg(), "--mode", "realtime", "--cycles", "5", "--rt",
                  "fifo=10,cpu=1000!")
    bus.accept()
    rc, out, err = bus.finish()
    assert rc == 2 and out == ""
    assert err.startswith("actuator_controller: real time: demanded but could not get: CPU affinity 1000")


# Root without CAP_SYS_NICE and CAP_IPC_LOCK, RLIMIT_RTPRIO 0 and a small RLIMIT_MEMLOCK: what an
# ordinary user has.
NO_RIGHTS = ("setpriv", "--bounding-set=-sys_nice,-ipc_lock", "--inh-caps=-sys_nice,-ipc_lock", "prlimit",
             "--rtprio=0", "--memlock=65536")


def _have_setpriv() -> bool:
    try:
        return subprocess.run([*NO_RIGHTS, "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


needs_setpriv = pytest.mark.skipif(not _have_setpriv(), reason="setpriv/prlimit cannot drop rights here")


@needs_setpriv
def test_c_controller_without_rights_says_so_once_and_runs(c_build: Path, tmp_path: Path) -> None:
    bus = FakeBus(c_build, tmp_path, _cfg(), "--mode", "realtime", "--cycles", "5", "--rt", "fifo=80,mlock",
                  wrap=NO_RIGHTS)
    _realtime_run(bus)
    rc, out, err = bus.finish()
    assert rc == 0, err
    assert err.count("\n") == 1, err
    assert "real time: could not get mlockall (" in err and "needs root, CAP_IPC_LOCK" in err
    assert ("SCHED_FIFO 80 (Operation not permitted: needs root, CAP_SYS_NICE or RLIMIT_RTPRIO >= 80 "
            "(it is 0))") in err
    got = json.loads(out)["rt"]
    assert (got["fifo"], got["mlock"]) == (0, False) and got["asked"]["fifo"] == 80


@needs_setpriv
def test_c_controller_without_rights_demanded_exits_2(c_build: Path, tmp_path: Path) -> None:
    bus = FakeBus(c_build, tmp_path, _cfg(), "--mode", "realtime", "--rt", "fifo=80!", wrap=NO_RIGHTS)
    bus.accept()
    rc, out, err = bus.finish()
    assert rc == 2 and out == ""
    assert "real time: demanded but could not get: SCHED_FIFO 80 (Operation not permitted" in err


@needs_setpriv
def test_plant_without_rights_says_so_once() -> None:
    code = "from plant_py import rt; st, e = rt.apply(rt.parse('fifo=80,mlock,gc=off')); print(e, st.fifo)"
    r = subprocess.run([*NO_RIGHTS, sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["None", "0"]
    assert r.stderr.count("\n") == 1 and "SCHED_FIFO 80 (Operation not permitted" in r.stderr
