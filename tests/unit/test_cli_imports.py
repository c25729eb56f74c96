"""`rig run` must not import scipy: it costs about 1 s natively and tens of seconds per process in the
emulated VM, where every HIL test of the CLI starts one (rig/analysis/options.py)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rig.paths import REPO

pytestmark = pytest.mark.unit

_PROBE = """
import sys
from rig.cli import build_parser
build_parser().parse_args(["run", "scenarios/nominal_wr1.toml"])
import rig.runner, rig.bus.plantserver, rig.bus.guest, plant_py.serve, plant_py.node
print(sorted(m for m in sys.modules if m == "scipy" or m.startswith("scipy.")
             or m == "matplotlib" or m.startswith("rig.analysis.")))
"""


def test_the_run_path_imports_no_scipy() -> None:
    r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "['rig.analysis.options']", r.stdout


def test_rig_analysis_still_exports_its_api_on_first_use() -> None:
    import rig.analysis as ra

    assert ra.analyse.__module__ == "rig.analysis.margins"
    assert ra.PlantParams.__module__ == "rig.analysis.model"
    with pytest.raises(AttributeError):
        _ = ra.no_such_name  # type: ignore[attr-defined]
