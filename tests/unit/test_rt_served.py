"""A real-time run through the served emulator (plant_py/serve.py, plant_py/rt.py): the request's
``rt`` applied at the run's start as ``--rt`` is, and scheduling, affinity, memory lock and the
collector put back after the run; natively, every call on the process made on a fake
(rt.System), the bus a socketpair. The same over real vcan, in the VM: tests/hil/test_fast_suite.py."""

from __future__ import annotations

import errno
import json
import os
import socket
from pathlib import Path
from typing import Any

import pytest

from plant_py import rt, serve
from plant_py.transport import RawCanBus

pytestmark = pytest.mark.unit
REPO = Path(__file__).resolve().parents[2]
NOMINAL = str(REPO / "scenarios" / "nominal_wr1.toml")
OTHER, FIFO = os.SCHED_OTHER, os.SCHED_FIFO
EPERM = OSError(errno.EPERM, os.strerror(errno.EPERM))


class FakeSystem(rt.System):
    """A process's scheduling, affinity, memory lock and collector, in memory; ``deny`` names the
    calls that fail as without the rights (EPERM), ``online`` the CPUs that exist."""

    def __init__(self, cpus: set[int] | None = None, online: set[int] | None = None) -> None:
        self.policy, self.priority = OTHER, 0
        self.cpus = set(cpus if cpus is not None else {0, 1})
        self.online = set(online if online is not None else {0, 1})
        self.locked, self.gc_enabled, self.frozen = False, True, False
        self.deny: set[str] = set()
        self.calls: list[tuple[Any, ...]] = []
        self.on_call: Any = None  # called before every changing call (a test looks at the bus then)

    def state(self) -> tuple[Any, ...]:
        return self.policy, self.priority, sorted(self.cpus), self.locked, self.gc_enabled, self.frozen

    def _call(self, *what: Any) -> None:
        self.calls.append(what)
        if self.on_call is not None:
            self.on_call(what)

    def affinity(self) -> set[int]:
        return set(self.cpus)

    def set_affinity(self, cpus: set[int]) -> None:
        self._call("set_affinity", sorted(cpus))
        if "set_affinity" in self.deny or not cpus <= self.online:
            raise OSError(errno.EINVAL, os.strerror(errno.EINVAL))
        self.cpus = set(cpus)

    def scheduler(self) -> tuple[int, int]:
        return self.policy, self.priority

    def set_scheduler(self, policy: int, priority: int) -> None:
        self._call("set_scheduler", policy, priority)
        if "set_scheduler" in self.deny:
            raise EPERM
        self.policy, self.priority = policy, priority

    def mlockall(self) -> int:
        self._call("mlockall")
        if "mlockall" in self.deny:
            return errno.EPERM
        self.locked = True
        return 0

    def munlockall(self) -> int:
        self._call("munlockall")
        self.locked = False
        return 0

    def rlimit(self, which: int) -> int:
        return 0

    def gc_freeze(self, disable: bool) -> None:
        self._call("gc_freeze", disable)
        self.frozen = True
        self.gc_enabled = self.gc_enabled and not disable

    def gc_state(self) -> bool:
        return self.gc_enabled

    def gc_thaw(self, enable: bool) -> None:
        self._call("gc_thaw", enable)
        self.frozen = False
        self.gc_enabled = self.gc_enabled or enable


# --- apply / save / restore -----------------------------------------------------------------------

def test_everything_obtained_is_put_back_in_reverse_order() -> None:
    fake = FakeSystem()
    before = fake.state()
    saved = rt.save(fake)
    said: list[str] = []
    st, err = rt.apply(rt.parse("fifo=80,mlock,cpu=1,gc=off"), say=said.append, host=fake)
    assert err is None and not said
    assert fake.state() == (FIFO, 80, [1], True, False, True)
    assert st.as_dict() == {"asked": {"fifo": 80, "mlock": True, "cpu": 1, "gc": "off"},
                            "fifo": 80, "mlock": True, "cpu": 1, "gc": "off", "missing": ""}
    assert rt.restore(saved, st, fake) == []
    assert fake.state() == before
    assert fake.calls == [("set_affinity", [1]), ("mlockall",), ("set_scheduler", FIFO, 80),
                          ("gc_freeze", True),
                          ("set_scheduler", OTHER, 0), ("munlockall",), ("set_affinity", [0, 1]),
                          ("gc_thaw", True)]


def test_only_what_was_obtained_is_undone() -> None:
    fake = FakeSystem()
    fake.deny = {"set_scheduler", "mlockall"}
    saved = rt.save(fake)
    said: list[str] = []
    st, err = rt.apply(rt.parse("fifo=80,mlock,cpu=1"), say=said.append, host=fake)
    assert err is None and len(said) == 1  # requested, not had: said once, the run goes on
    assert said[0].startswith("plant_py: real time: could not get mlockall (Operation not permitted")
    assert "SCHED_FIFO 80 (Operation not permitted: needs root, CAP_SYS_NICE" in said[0]
    n = len(fake.calls)
    assert rt.restore(saved, st, fake) == []
    assert fake.calls[n:] == [("set_affinity", [0, 1])]  # the scheduler and the lock were never changed
    assert fake.state() == (OTHER, 0, [0, 1], False, True, False)


def test_a_collector_that_was_off_stays_off_and_a_missing_cpu_is_named() -> None:
    fake = FakeSystem(cpus={0}, online={0})
    fake.gc_enabled = False
    saved = rt.save(fake)
    st, err = rt.apply(rt.parse("cpu=3!,gc=freeze"), say=pytest.fail, host=fake)
    assert err == ("plant_py: real time: demanded but could not get: CPU affinity 3 (CPU 3 does not exist or "
                   "is not available; available: 0: Invalid argument)")
    rt.restore(saved, st, fake)
    assert fake.calls[-1] == ("gc_thaw", False) and fake.state() == (OTHER, 0, [0], False, False, False)


def test_what_cannot_be_put_back_is_named_and_the_rest_is_put_back() -> None:
    fake = FakeSystem()
    saved = rt.save(fake)
    st, _ = rt.apply(rt.parse("fifo=10,cpu=0"), host=fake)
    fake.deny = {"set_scheduler"}
    assert rt.restore(saved, st, fake) == ["scheduling policy 0 priority 0 (Operation not permitted)"]
    assert fake.cpus == {0, 1}


# --- the served emulator's run requests -----------------------------------------------------------

class _PairBus(RawCanBus):
    """A SOCK_SEQPACKET socketpair standing in for the raw CAN socket (what open_bus returns)."""

    def __init__(self) -> None:  # not RawCanBus's: no AF_CAN here
        self.socket, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.peer.setblocking(False)
        self.closed = False

    def set_filters(self, filters: Any) -> None:
        pass

    def shutdown(self) -> None:
        self.socket.close()
        self.closed = True

    def frames(self) -> int:
        n = 0
        while True:
            try:
                if not self.peer.recv(16):  # the node's end is closed
                    return n
            except BlockingIOError:
                return n
            n += 1


@pytest.fixture
def served(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> Any:
    """(server on a fake system, ask(request) -> (replies, its bus or None), the buses opened): each
    run ends at once (the end request is queued before the run request is handled)."""
    buses: list[_PairBus] = []

    def open_bus(bustype: str, channel: str) -> _PairBus:
        buses.append(_PairBus())
        return buses[-1]

    monkeypatch.setattr(serve, "open_bus", open_bus)
    r, w = os.pipe()
    srv = serve.Server("pair", requests_fd=r)
    srv.system = fake = FakeSystem()

    def ask(run: dict[str, Any]) -> tuple[list[dict[str, Any]], _PairBus | None]:
        n = len(buses)
        capsys.readouterr()
        os.write(w, b'{"end": true}\n')
        srv._request(json.dumps({"run": run}).encode())
        srv.lines.read()  # an end left over by a run that did not start
        replies = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
        return replies, buses[n] if len(buses) > n else None

    yield srv, fake, ask, buses
    os.close(r)
    os.close(w)
    for b in buses:
        b.peer.close()
        if not b.closed:
            b.shutdown()


def _run(tmp_path: Path, name: str, **kw: Any) -> dict[str, Any]:
    return {"scenario": NOMINAL, "log": str(tmp_path / f"{name}.log"),
            "stats_json": str(tmp_path / f"{name}.json"), **kw}


def test_a_real_time_run_gets_its_options_and_the_next_run_starts_as_before(served: Any,
                                                                             tmp_path: Path) -> None:
    srv, fake, ask, buses = served
    before = fake.state()
    on_bus: list[tuple[str, int]] = []  # (call, frames on the bus by then)
    fake.on_call = lambda what: on_bus.append((what[0], buses[-1].frames()))
    replies, bus = ask(_run(tmp_path, "rt", mode="realtime", rt="fifo=80,cpu=1,gc=off"))
    assert replies[0] == {"started": True}, replies
    stats = replies[-1]["stats"]
    assert stats["rt"] == {"asked": {"fifo": 80, "mlock": False, "cpu": 1, "gc": "off"},
                           "fifo": 80, "mlock": False, "cpu": 1, "gc": "off", "missing": ""}
    assert json.loads((tmp_path / "rt.json").read_text()) == stats
    log = (tmp_path / "rt.log").read_text().splitlines()
    assert "served" in log[0] and json.loads(log[-1]) == stats and len(log) == 2
    assert on_bus[:3] == [("set_affinity", 0), ("set_scheduler", 0), ("gc_freeze", 0)]  # before the boot-up
    assert fake.state() == before  # put back after the run
    assert fake.calls[3:] == [("set_scheduler", OTHER, 0), ("set_affinity", [0, 1]), ("gc_thaw", True)]
    assert bus is not None and bus.closed

    n = len(fake.calls)
    fake.on_call = None
    replies, _ = ask(_run(tmp_path, "lock", mode="lockstep"))
    assert replies[0] == {"started": True}
    assert fake.calls[n:] == []  # a lock-step run: nothing asked, nothing touched
    assert replies[-1]["stats"]["rt"] == rt.RtState(asked=rt.RtOptions()).as_dict()  # as a one-run emulator's


def test_what_is_requested_and_not_had_is_said_in_the_runs_log(served: Any, tmp_path: Path) -> None:
    srv, fake, ask, _ = served
    fake.deny = {"set_scheduler"}
    replies, _ = ask(_run(tmp_path, "rt", mode="realtime", rt="fifo=80,gc=off"))
    assert replies[0] == {"started": True}
    log = (tmp_path / "rt.log").read_text().splitlines()
    assert len(log) == 3 and log[1].startswith("plant_py: real time: could not get SCHED_FIFO 80 (Operation "
                                               "not permitted") and log[1].endswith("; going on without")
    assert replies[-1]["stats"]["rt"]["missing"].startswith("SCHED_FIFO 80")
    assert fake.state() == (OTHER, 0, [0, 1], False, True, False)


def test_a_demanded_item_not_had_fails_that_run_only(served: Any, tmp_path: Path) -> None:
    srv, fake, ask, _ = served
    fake.deny = {"set_scheduler"}
    replies, bus = ask(_run(tmp_path, "bad", mode="realtime", rt="fifo=80!,cpu=1,gc=off"))
    want = ("plant_py: real time: demanded but could not get: SCHED_FIFO 80 (Operation not permitted: "
            "needs root, CAP_SYS_NICE or RLIMIT_RTPRIO >= 80 (it is 0))")
    assert replies == [{"error": want, "exit_code": 2}]  # the one-run emulator's message; it exits 2
    assert (tmp_path / "bad.log").read_text().splitlines()[-1] == want
    assert bus is not None and bus.frames() == 0 and bus.closed  # no boot-up: the run never started
    assert fake.state() == (OTHER, 0, [0, 1], False, True, False)  # the CPU and the collector put back
    fake.deny = set()
    replies, _ = ask(_run(tmp_path, "next", mode="realtime", rt="fifo=80!"))
    assert replies[0] == {"started": True} and replies[-1]["stats"]["rt"]["fifo"] == 80
    assert fake.state() == (OTHER, 0, [0, 1], False, True, False)


@pytest.mark.parametrize("spec, msg", [("fifo=100", "plant_py: --rt: fifo: SCHED_FIFO priority must be an "
                                                    "integer 1..99, got '100'"),
                                       (7, "plant_py: rt: an --rt SPEC string or null (got 7)")])
def test_a_bad_rt_is_refused_before_anything_is_opened(served: Any, tmp_path: Path, spec: Any,
                                                       msg: str) -> None:
    srv, fake, ask, _ = served
    replies, bus = ask(_run(tmp_path, "bad", mode="realtime", rt=spec))
    assert replies == [{"error": msg, "exit_code": 2}] and bus is None and fake.calls == []
