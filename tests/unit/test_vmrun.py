"""rig.vmrun without booting a VM: what the host does when the guest ran nothing or was interrupted.
(The guest's part over real vcan is tests/hil/test_fast_suite.py.)"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import pytest

from rig import vmrun
from rig.inputs.case import load_case

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.unit


def _cases() -> list:
    return [load_case(REPO / "scenarios" / n) for n in ("nominal_wr1.toml", "ks0_wr1.toml")]


def test_the_guest_gets_light_plans_and_runs_it_never_started_are_not_results(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: dict[str, object] = {}

    def fake_vm(argv: list[str], rwdirs: list[Path], interfaces: list[str]) -> int:
        job = pickle.loads(Path(argv[3]).read_bytes())
        seen.update(job)
        return 1  # the guest failed before running anything

    monkeypatch.setattr(vmrun.vm, "run_in_vm", fake_vm)
    results, interrupted, _ = vmrun.run_suite_vm(_cases(), "vcan0", tmp_path, print_tables=False)
    assert results == [] and not interrupted
    plans = seen["plans"]
    assert isinstance(plans, list) and [p.name for p in plans] == ["nominal_wr1", "ks0_wr1"]
    assert all(isinstance(p.ref_lsb, bytes) and p.refs_bytes().startswith(b"RIGREFS1") for p in plans)
    left = [p.name for p in tmp_path.iterdir()]
    assert left == ["host_timing.json"], "empty run folders and the manifest are removed"


def test_an_interrupted_run_is_recorded_and_scored_as_far_as_it_went(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def fake_vm(argv: list[str], rwdirs: list[Path], interfaces: list[str]) -> int:
        plan = pickle.loads(Path(argv[3]).read_bytes())["plans"][0]
        plan.canlog.write_bytes(b"")  # the run had started: rig_host created its log
        raise KeyboardInterrupt

    monkeypatch.setattr(vmrun.vm, "run_in_vm", fake_vm)
    results, interrupted, _ = vmrun.run_suite_vm(_cases(), "vcan0", tmp_path, print_tables=False)
    assert interrupted and len(results) == 1
    res = results[0]
    assert not res.passed and "VM ended before this run finished" in (res.error or "")
    assert (res.out_dir / "recording.mcap").exists()
    assert json.loads((res.out_dir / "summary.json").read_text())["passed"] is False


def _guest_finishes(plan: object) -> None:
    """What the guest leaves when a run is over: its .canlog, then bus.json (renamed into place)."""
    plan.canlog.write_bytes(b"")  # type: ignore[attr-defined]
    (plan.out_dir / vmrun.BUS_JSON).write_text(json.dumps(  # type: ignore[attr-defined]
        {"cycles_done": 0, "wall_s": 0.0, "error": None, "stages": {}, "case_s": 0.1}) + "\n")


def _wait_for(path: Path, timeout_s: float) -> bool:
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if path.exists():
            return True
        time.sleep(0.05)
    return False


def _two_runs_vm(monkeypatch: pytest.MonkeyPatch, wait_s: float) -> dict[str, bool]:
    """A fake VM that finishes run 1, waits up to wait_s for the host to score it, then finishes
    run 2; seen["scored_during_vm"] says whether the host did."""
    seen: dict[str, bool] = {}

    def fake_vm(argv: list[str], rwdirs: list[Path], interfaces: list[str]) -> int:
        plans = pickle.loads(Path(argv[3]).read_bytes())["plans"]
        assert argv[4] == "vcan0"  # the executor starts the served emulator on it before its imports
        _guest_finishes(plans[0])
        seen["scored_during_vm"] = _wait_for(plans[0].out_dir / "summary.json", wait_s)
        _guest_finishes(plans[1])
        return 0

    monkeypatch.setattr(vmrun.vm, "run_in_vm", fake_vm)
    return seen


def test_a_finished_run_is_scored_while_the_vm_runs_the_next(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RIG_VM_OVERLAP", "1")
    seen = _two_runs_vm(monkeypatch, 60.0)  # the host takes run 1 up while the guest is on run 2
    results, interrupted, _ = vmrun.run_suite_vm(_cases(), "vcan0", tmp_path, print_tables=False)
    assert seen["scored_during_vm"], "run 1 was not recorded and scored before the VM returned"
    assert [r.name for r in results] == ["nominal_wr1", "ks0_wr1"] and not interrupted
    timing = json.loads((tmp_path / "host_timing.json").read_text())
    assert timing["runs_scored_during_vm"] == 1


def test_the_host_keeps_off_the_cores_while_the_guest_runs_a_real_time_scenario(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RIG_VM_OVERLAP", "1")
    cases = [load_case(REPO / "scenarios" / n) for n in ("nominal_wr1.toml", "realtime_wr1.toml")]
    seen: dict[str, bool] = {}

    def fake_vm(argv: list[str], rwdirs: list[Path], interfaces: list[str]) -> int:
        plans = pickle.loads(Path(argv[3]).read_bytes())["plans"]
        assert plans[1].mode == "realtime"
        _guest_finishes(plans[0])  # the guest is now on the real-time run
        seen["scored_during_realtime"] = _wait_for(plans[0].out_dir / "summary.json", 1.5)
        _guest_finishes(plans[1])
        seen["scored_after"] = _wait_for(plans[0].out_dir / "summary.json", 60.0)
        return 0

    monkeypatch.setattr(vmrun.vm, "run_in_vm", fake_vm)
    results, _, _ = vmrun.run_suite_vm(cases, "vcan0", tmp_path, print_tables=False)
    assert not seen["scored_during_realtime"], "the host worked while the guest ran in real time"
    assert seen["scored_after"] and len(results) == 2


def test_without_spare_cores_the_host_waits_for_the_vm_then_uses_every_core(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RIG_VM_OVERLAP", raising=False)
    monkeypatch.setattr(vmrun.os, "cpu_count", lambda: 2)
    assert not vmrun.overlap_host_work()
    seen = _two_runs_vm(monkeypatch, 1.0)
    results, _, _ = vmrun.run_suite_vm(_cases(), "vcan0", tmp_path, print_tables=False)
    assert not seen["scored_during_vm"] and [r.name for r in results] == ["nominal_wr1", "ks0_wr1"]
    assert all((r.out_dir / "summary.json").exists() for r in results)
    assert json.loads((tmp_path / "host_timing.json").read_text())["runs_scored_during_vm"] == 0
