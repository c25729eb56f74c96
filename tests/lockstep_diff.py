"""When two lock-step runs that must be equal are not: the first differing cycle and the frames of
both recordings around it (ID, data, kernel time, which process sent it), so a failure under load
says where it came from (docs/hil.md "The recording's order").

    assert_same_runs(a, b, fields=("counts", "u_V"), labels=("rig", "cia402"))

Used by the lock-step equality tests of tests/hil (test_hil.py, test_gateway.py,
test_cia402_controller.py, test_fast_suite.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rig.record.canlog import Frame, read_canlog
from rig.record.extract import CycleData
from rig.record.order import early_frames, format_frames, window
from rig.score.result import ScenarioResult

FIELDS = ("counts", "u_V", "fb_bytes")


def _rows_differ(x: object, y: object, field: str) -> list[int]:
    if field == "fb_bytes":
        xs, ys = list(x), list(y)  # type: ignore[call-overload]
        return [k for k, (p, q) in enumerate(zip(xs, ys, strict=False)) if p != q]
    xa, ya = np.asarray(x), np.asarray(y)
    n = min(len(xa), len(ya))
    same = (xa[:n] == ya[:n]) | (np.isnan(xa[:n]) & np.isnan(ya[:n]) if xa.dtype.kind == "f" else False)
    return [int(k) for k in np.flatnonzero(~np.all(np.asarray(same).reshape(n, -1), axis=1))]


def first_difference(a: CycleData, b: CycleData, fields: Sequence[str] = FIELDS,
                     n: int | None = None) -> tuple[int, str] | None:
    """(0-based row, field) of the first row where any of ``fields`` differs, within the first ``n`` rows
    (default: all; a different number of rows is a difference at the shorter one's end)."""
    rows = min(a.cycles, b.cycles) if n is None else n
    found: list[tuple[int, str]] = []
    for f in fields:
        found += [(k, f) for k in _rows_differ(getattr(a, f)[:rows], getattr(b, f)[:rows], f)[:1]]
    if n is None and a.cycles != b.cycles:
        found.append((rows, f"cycles ({a.cycles} against {b.cycles})"))
    return min(found) if found else None


def _frames(res: ScenarioResult) -> list[Frame] | None:
    path = Path(res.out_dir) / "recording.canlog"
    return read_canlog(path) if path.exists() else None


def run_context(res: ScenarioResult, row: int, label: str) -> str:
    """One run's side: its folder, frames recorded before the SYNC they answer, and the frames from the
    cycle before ``row`` to the cycle after it (``!``: stamped before a frame recorded earlier;
    ``<``: recorded before the SYNC it answers)."""
    frames = _frames(res)
    head = f"--- {label}: {res.out_dir}"
    if frames is None:
        return f"{head}: no recording.canlog"
    early = early_frames(frames)
    taken = res.data.early_frames if res.data is not None else "?"
    lines = [f"{head} ({len(frames)} frames; recorded before the SYNC they answer: {len(early)}, "
             f"taken for it by the extraction: {taken}"
             + (f"; first in cycles {sorted({e.cycle for e in early})[:8]}" if early else "") + ")"]
    lo, hi = window(frames, row + 1)
    lines.append(format_frames(frames, lo, hi, frozenset(e.index for e in early)))
    return "\n".join(lines)


def _row_text(d: CycleData | None, row: int, field: str) -> str:
    if d is None or row >= d.cycles or field not in FIELDS:
        return "-"
    v = getattr(d, field)[row]
    return v.hex(" ") if isinstance(v, bytes) else str(np.asarray(v).tolist())


def explain(a: ScenarioResult, b: ScenarioResult, row: int, field: str,
            labels: tuple[str, str] = ("a", "b")) -> str:
    """The message of a failed comparison: what differs at ``row``, then both recordings around it."""
    out = [f"lock-step runs differ first at cycle {row + 1} (row {row}) in {field}:"]
    for lab, r in zip(labels, (a, b), strict=True):
        out.append(f"  {lab}: counts {_row_text(r.data, row, 'counts')}  u_V {_row_text(r.data, row, 'u_V')}")
        if field == "fb_bytes":
            out.append(f"  {lab}: fb_bytes {_row_text(r.data, row, 'fb_bytes')}")
    for lab, r in zip(labels, (a, b), strict=True):
        out.append(run_context(r, row, lab))
    return "\n".join(out)


def assert_same_runs(a: ScenarioResult, b: ScenarioResult, fields: Sequence[str] = FIELDS,
                     n: int | None = None, labels: tuple[str, str] = ("a", "b")) -> None:
    """Fail with :func:`explain`'s message when the runs differ in any of ``fields`` (rows < n)."""
    assert a.data is not None and b.data is not None, (a.error, b.error)
    d = first_difference(a.data, b.data, fields, n)
    if d is not None:
        raise AssertionError(explain(a, b, d[0], d[1], labels))


def assert_matches(res: ScenarioResult, field: str, expected: np.ndarray, label: str = "bus run",
                   atol: float = 0.0) -> None:
    """One run against arrays of its own (the one-process simulation): the first differing row and the
    run's frames around it."""
    assert res.data is not None, res.error
    got = np.asarray(getattr(res.data, field))
    n = min(len(got), len(expected))
    bad = np.flatnonzero(~np.all(np.isclose(got[:n], expected[:n], rtol=0, atol=atol).reshape(n, -1), axis=1))
    if bad.size:
        row = int(bad[0])
        raise AssertionError(f"{label} differs from the expected {field} first at cycle {row + 1}: "
                             f"{got[row].tolist()} against {np.asarray(expected[row]).tolist()}\n"
                             + run_context(res, row, label))


__all__ = ["assert_matches", "assert_same_runs", "explain", "first_difference", "run_context"]
