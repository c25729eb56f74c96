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
