"""Where the rig finds its own files: the repository, the C build, the shipped scenarios."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BUILD_DIR = Path(os.environ.get("ACTUATOR_BUILD_DIR", REPO / "build" / "controller_c"))
SCENARIOS = REPO / "scenarios"
ACCEPTANCE = SCENARIOS / "acceptance.txt"
BUILD_HINT = ("build it with: cmake -S controller_c -B build/controller_c -G Ninja && "
              "cmake --build build/controller_c (scripts/setup.sh does it)")
