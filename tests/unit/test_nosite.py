"""Python without site in the VM (docs/hil.md "Python without site"): rig.vmrun starts the guest's
executor with ``python -S``; its Python children get -S too and still find site-packages (after the
rest of sys.path, without running any .pth file)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rig import vmrun

pytestmark = pytest.mark.unit
REPO = Path(__file__).resolve().parents[2]

_CHILD = """
import json, subprocess, sys
from rig.bus.plantspawn import add_site_packages, child_env, python_argv, site_packages
add_site_packages()
import numpy  # a third-party module: site-packages is on the path without site
env = child_env()
grandchild = subprocess.run([*python_argv(), "-c",
                             "import sys, numpy; print(sys.flags.no_site, 'numpy' in sys.modules)"],
                            env=env, capture_output=True, text=True, check=True).stdout.split()
print(json.dumps({"argv": python_argv(), "sites": site_packages(), "pythonpath": env["PYTHONPATH"],
                  "editable": any("__editable__" in m for m in sys.modules), "grandchild": grandchild,
                  "last": sys.path[-len(site_packages()):]}))
"""


def test_a_no_site_executor_passes_no_site_on_and_keeps_site_packages_reachable(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-S", "-c", _CHILD], env=env, cwd=tmp_path, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["argv"] == [sys.executable, "-S"]
    assert got["sites"] and got["last"] == got["sites"], "site-packages last on sys.path"
    assert all(s in got["pythonpath"].split(os.pathsep) for s in got["sites"])
    assert not got["editable"], "no .pth file ran (the editable install's finder among them)"
    assert got["grandchild"] == ["1", "True"]


def test_the_guest_executor_runs_without_site_unless_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RIG_VM_SITE", raising=False)
    assert vmrun.guest_python() == [sys.executable, "-S"]
    monkeypatch.setenv("RIG_VM_SITE", "1")
    assert vmrun.guest_python() == [sys.executable]
