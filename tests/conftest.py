"""Shared fixtures. Tests are marked by tier from their folder (unit / sim / hil)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
BUILD_DIR = Path(os.environ.get("ACTUATOR_BUILD_DIR", REPO / "build" / "controller_c"))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        tier = Path(str(item.fspath)).parent.name
        if tier in ("unit", "sim", "hil"):
            item.add_marker(getattr(pytest.mark, tier))


@pytest.fixture(scope="session")
def c_build() -> Path:
    """Configure and build controller_c once per session (idempotent, fast when up to date)."""
    if not (BUILD_DIR / "build.ninja").exists():
        subprocess.run(["cmake", "-S", str(REPO / "controller_c"), "-B", str(BUILD_DIR), "-G", "Ninja",
                        "-DCMAKE_BUILD_TYPE=Release"], check=True, capture_output=True)
    r = subprocess.run(["cmake", "--build", str(BUILD_DIR)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.fail(f"controller_c build failed:\n{r.stdout}\n{r.stderr}")
    return BUILD_DIR


@pytest.fixture(scope="session")
def synthetic_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Run folders like `rig run` leaves (canlog, MCAP, summary.json), made without a bus from the
    one-process simulation (rig.report.synth): nominal_wr1, fault_injection, load_change, a partial
    one (100 of 318 cycles) and a crash-recovered one (.canlog only)."""
    from rig.report.synth import make_run

    root = tmp_path_factory.mktemp("synthetic_runs")
    scn = REPO / "scenarios"
    out = {name: make_run(scn / f"{name}.toml", root / name) for name in ("nominal_wr1", "fault_injection",
                                                                           "load_change")}
    out["partial"] = make_run(scn / "nominal_wr1.toml", root / "partial", cycles=100)
    out["canlog_only"] = make_run(scn / "nominal_wr1.toml", root / "canlog_only", mcap=False, summary=False)
    return out


@pytest.fixture(scope="session")
def memo_platform() -> tuple[object, object]:
    """(geometry, excursions) of the shipped platform/memo.toml (plant_py.platform)."""
    import tomllib

    from plant_py import platform as pf

    with (REPO / "platform" / "memo.toml").open("rb") as f:
        t = tomllib.load(f)
    return pf.geometry_from_table(t), pf.excursions_from_table(t)
