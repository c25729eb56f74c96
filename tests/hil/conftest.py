"""HIL tier: real processes over real SocketCAN (vcan).

Never falls back to a mock bus. Without a usable vcan0 these tests skip with a loud reason,
and fail instead when RIG_REQUIRE_HIL=1 (test.sh sets it: there the tier must really run,
natively on a kernel with vcan, or inside the VM of docs/reference.md §7).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from rig.bus.canif import bring_up_vcan
from rig.bus.plantserver import PlantServer
from rig.errors import InterfaceError
from rig.score.result import ScenarioResult

IFACE = os.environ.get("RIG_HIL_INTERFACE", "vcan0")
REPO = Path(__file__).resolve().parents[2]
_SERVERS: list[PlantServer] = []  # the session's served emulator: not a stray of the test that (re)starts it


@pytest.fixture(scope="session")
def vcan(c_build: Path) -> str:
    try:
        bring_up_vcan(IFACE)
    except InterfaceError as exc:
        msg = f"HIL tier needs a real vcan interface: {exc}"
        if os.environ.get("RIG_REQUIRE_HIL") == "1":
            pytest.fail(msg, pytrace=False)
        pytest.skip("NOT RUN (HIL): " + msg)
    return IFACE


def _our_processes() -> list[str]:
    """Command lines of plant/controller/gateway processes still alive (strays)."""
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if "actuator_controller" in cmd or "-m plant_py" in cmd or cmd.split(" ")[0].endswith("/gateway"):
            out.append(f"{pid}: {cmd}")
    return out


@pytest.fixture(scope="session")
def plant_server(vcan: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[PlantServer]:
    """One served emulator (python -m plant_py --serve) for the session's runs, as `rig run` uses.

    Each test that passes it to run_scenario saves the emulator's start-up (about 10 s in the
    emulated VM). The served runs send the frames an emulator of their own sends
    (test_fast_suite.py proves it); the tests about the emulator's own process do not use it.
    """
    with PlantServer(vcan, log=tmp_path_factory.mktemp("plant_server") / "plant_server.log") as server:
        server.start()
        _SERVERS.append(server)
        try:
            yield server
        finally:
            _SERVERS.remove(server)


@pytest.fixture
def no_strays() -> Iterator[None]:
    """Fails the test if it leaves a plant or controller process behind."""
    before = set(_our_processes())
    yield
    served = {f"{s.proc.pid}:" for s in _SERVERS if s.proc is not None}
    left = [p for p in _our_processes() if p not in before and p.split(" ", 1)[0] not in served]
    assert not left, f"stray processes left behind: {left}"


@pytest.fixture(scope="session")
def nominal_lockstep(vcan: str, tmp_path_factory: pytest.TempPathFactory) -> ScenarioResult:
    """nominal_wr1 in lock-step with an emulator of its own: one run that several tests examine
    (each run costs tens of seconds in the emulated VM). Tests must not change it."""
    from rig.runner import run_scenario

    res = run_scenario(REPO / "scenarios" / "nominal_wr1.toml", vcan, tmp_path_factory.mktemp("nominal"),
                       mode="lockstep")
    assert res.error is None, res.error
    return res
