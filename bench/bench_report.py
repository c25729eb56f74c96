"""Report time for the acceptance set: figures of every run + the suite's report.html (natively).

Run folders are synthesised from the one-process simulation (rig.report.synth), like `rig run`
leaves them; the figure printed is the time `rig report` needs for them (target <= 10 s for 11
scenarios) and the HTML size (target < 5 MB).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rig.cli import acceptance_set  # noqa: E402
from rig.report.data import load_run  # noqa: E402
from rig.report.figures import write_figures  # noqa: E402
from rig.report.hooks import suite_artifacts  # noqa: E402
from rig.report.synth import make_run  # noqa: E402


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cases = []
        for f in acceptance_set():
            d = make_run(f, root / f.stem)
            c = json.loads((d / "summary.json").read_text())
            c["run_dir"] = str(d)
            cases.append(c)
        t0 = time.perf_counter()
        for c in cases:
            write_figures(load_run(Path(c["run_dir"])), Path(c["run_dir"]))
        t1 = time.perf_counter()
        html, junit = suite_artifacts(cases, root, root / "junit.xml")
        t2 = time.perf_counter()
        print(f"{len(cases)} scenarios: figures {t1 - t0:.2f} s, report.html + JUnit {t2 - t1:.2f} s, "
              f"total {t2 - t0:.2f} s (target <= 10 s); report.html {html.stat().st_size / 1e6:.2f} MB "
              "(target < 5 MB)")


if __name__ == "__main__":
    main()
