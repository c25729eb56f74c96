"""bench/bench_rt.py's reading of cyclictest: the floor the rig's latency is compared with."""

from __future__ import annotations

import importlib.util

import pytest

from rig.paths import REPO

pytestmark = pytest.mark.unit

_spec = importlib.util.spec_from_file_location("bench_rt", REPO / "bench" / "bench_rt.py")
assert _spec is not None and _spec.loader is not None
bench_rt = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_rt)

# cyclictest -m -q -t1 -p80 -i20000 -h30000 (rt-tests 2.x) prints the histogram, no "T:" line
_HIST = "# /dev/cpu_dma_latency set to 0us\n# Histogram\n" + "".join(
    f"{us:06d} {n:06d}\n" for us, n in ((0, 0), (100, 50), (200, 40), (3000, 8), (9000, 1), (29999, 0))) + (
    "# Total: 000000100\n# Min Latencies: 00100\n# Avg Latencies: 00300\n# Max Latencies: 31000\n"
    "# Histogram Overflows: 00001\n# Histogram Overflow at cycle number:\n# Thread 0: 00042\n")


def test_histogram_gives_p50_p99_with_overflows_at_the_max() -> None:
    got = bench_rt.parse_cyclictest(_HIST)
    assert got == {"cycles": 100, "min_us": 100, "avg_us": 300, "max_us": 31000,
                   "p50_us": 100, "p99_us": 9000}


def test_p99_of_a_histogram_whose_tail_is_overflows() -> None:
    text = _HIST.replace("009000 000001", "009000 000000").replace("Overflows: 00001", "Overflows: 00002")
    assert bench_rt.parse_cyclictest(text)["p99_us"] == 31000


def test_summary_line_without_histogram() -> None:
    line = "T: 0 ( 1234) P:80 I:20000 C:   1000 Min:    185 Act:  402 Avg:  466 Max:    3859\n"
    assert bench_rt.parse_cyclictest(line) == {"cycles": 1000, "min_us": 185, "avg_us": 466, "max_us": 3859,
                                              "p50_us": -1, "p99_us": -1}


def test_no_figures_is_a_clear_exit() -> None:
    with pytest.raises(SystemExit, match="no summary line"):
        bench_rt.parse_cyclictest("cyclictest: failed to set priority\n")
