"""python -m rig.analysis ... (same as `rig analyze ...`)."""

from __future__ import annotations

import sys

from rig.analysis.cli import main

sys.exit(main())
