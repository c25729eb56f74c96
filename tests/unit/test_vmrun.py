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
        job = pickle.loads(Path(argv[-1]).read_bytes())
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
        plan = pickle.loads(Path(argv[-1]).read_bytes())["plans"][0]
        plan.canlog.write_bytes(b"")  # the run had started: rig_host created its log
        raise KeyboardInterrupt

    monkeypatch.setattr(vmrun.vm, "run_in_vm", fake_vm)
    results, interrupted, _ = vmrun.run_suite_vm(_cases(), "vcan0", tmp_path, print_tables=False)
    assert interrupted and len(results) == 1
    res = results[0]
    assert not res.passed and "VM ended before this run finished" in (res.error or "")
    assert (res.out_dir / "recording.mcap").exists()
    assert json.loads((res.out_dir / "summary.json").read_text())["passed"] is False
