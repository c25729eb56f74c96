"""Run a sweep: chunks of cases on an executor (serial, a process pool, Dask distributed), results
streamed to disk in case order, resumable.

Output folder: ``cases.csv`` (written as chunks finish; flat memory), ``cases.jsonl`` (the same rows,
written at the end from the CSV), ``manifest.json`` (sweep file, fingerprint, case count, state),
``summary.json`` (counts, throughput, worst cases), and the plots (rig.sweep.plots).
"""

from __future__ import annotations

import collections
import csv
import heapq
import json
import math
import os
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.errors import ConfigError, RigError
from rig.sweep.evaluate import RESULT_COLS, Plan, evaluate_chunk
from rig.sweep.progress import Progress
from rig.sweep.spec import Sweep

N_WORST = 10
Items = list[tuple[int, dict[str, Any]]]


def columns(sw: Sweep) -> list[str]:
    return ["case", *sw.keys, *RESULT_COLS]


def plan_of(sw: Sweep) -> Plan:
    return Plan(str(sw.base), str(sw.path.parent.resolve()), sw.keys, sw.fingerprint)


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _parse(v: str) -> Any:
    """CSV cell back to a value: int, float, or the string."""
    if v == "":
        return None
    for t in (int, float):
        try:
            return t(v)
        except ValueError:
            pass
    return v


def read_rows(path: Path) -> Iterator[dict[str, Any]]:
    """Rows of a cases.csv as dicts (values parsed), streaming."""
    with path.open(newline="") as fh:
        for rec in csv.DictReader(fh):
            yield {k: _parse(v) for k, v in rec.items()}


# -- executors ----------------------------------------------------------------------------------------

def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool


class Executor:
    """submit(fn, *args) -> future with done() / result() / cancel(); close()."""

    name = "serial"
    workers = 1

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        raise NotImplementedError

    def close(self) -> None:
        pass


class _Done:
    def __init__(self, value: Any) -> None:
        self._value = value

    def done(self) -> bool:
        return True

    def result(self) -> Any:
        return self._value

    def cancel(self) -> bool:
        return True


class SerialExecutor(Executor):
    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return _Done(fn(*args))


class PoolExecutor(Executor):
    name = "pool"

    def __init__(self, workers: int | None = None) -> None:
        import concurrent.futures as cf
        import multiprocessing as mp

        self.workers = workers or os.cpu_count() or 1
        self._pool = cf.ProcessPoolExecutor(self.workers, mp_context=mp.get_context("forkserver"),
                                            initializer=_ignore_sigint)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self._pool.submit(fn, *args)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class DaskExecutor(Executor):
    name = "dask"

    def __init__(self, scheduler: str | None = None, local_workers: int | None = None) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise RigError("Dask is not installed: pip install 'dask[distributed]'") from None
        self._cluster = None
        if scheduler:
            self._client = Client(scheduler)
        else:
            self._cluster = LocalCluster(n_workers=local_workers or 2, threads_per_worker=1, processes=True,
                                         dashboard_address=None, host="127.0.0.1", silence_logs=40)
            self._client = Client(self._cluster)
        self.workers = max(1, len(self._client.scheduler_info().get("workers", {})) or (local_workers or 1))

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self._client.submit(fn, *args, pure=False)

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


def make_executor(kind: str, workers: int | None = None, scheduler: str | None = None) -> Executor:
    if kind == "serial":
        return SerialExecutor()
    if kind == "pool":
        return PoolExecutor(workers)
    if kind == "dask":
        return DaskExecutor(scheduler, workers)
    raise ValueError(f"unknown executor {kind!r}")


def run_chunks(ex: Executor, plan: Plan, chunks: Sequence[Items], window: int | None = None
               ) -> Iterator[list[dict[str, Any]]]:
    """Rows of each chunk, in chunk order, with at most ``window`` chunks in flight.

    On KeyboardInterrupt, the chunks already finished are yielded first (out of order), then the
    interrupt propagates.
    """
    win = window or max(2, 3 * ex.workers)
    pending: collections.deque[Any] = collections.deque()
    it = iter(chunks)
    try:
        for ch in it:
            pending.append(ex.submit(evaluate_chunk, plan, ch))
            if len(pending) >= win:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    except KeyboardInterrupt:
        finished = [f for f in pending if f.done()]
        for f in pending:
            f.cancel()
        for f in finished:
            try:
                rows = f.result()
            except BaseException:  # noqa: BLE001 - cancelled or failed while stopping: not on disk
                continue
            yield rows
        raise


# -- the sweep ----------------------------------------------------------------------------------------

@dataclass
class Outcome:
    out_dir: Path
    n_cases: int
    n_done: int
    n_pass: int
    n_failed: int  # status failed (could not run)
    wall_s: float
    rate: float
    executor: str
    workers: int
    interrupted: bool = False
    worst: list[dict[str, Any]] = field(default_factory=list)


class _Worst:
    """The N_WORST highest-severity rows (failed cases rank first), streaming."""

    def __init__(self) -> None:
        self._h: list[tuple[float, int, dict[str, Any]]] = []

    def push(self, row: dict[str, Any]) -> None:
        sev = float(row["severity"]) if row["status"] == "ok" else math.inf
        sev = math.inf if math.isnan(sev) else sev
        key = (sev, -int(row["case"]), row)
        if len(self._h) < N_WORST:
            heapq.heappush(self._h, key)
        elif key[:2] > self._h[0][:2]:
            heapq.heapreplace(self._h, key)

    def rows(self) -> list[dict[str, Any]]:
        return [r for _, _, r in sorted(self._h, key=lambda k: (-k[0], -k[1]))]


def _manifest(sw: Sweep, state: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"sweep": str(sw.path), "name": sw.name, "base": str(sw.base), "fingerprint": sw.fingerprint,
            "inputs": dict(sw.inputs), "n_cases": sw.n_cases, "keys": list(sw.keys), "state": state,
            **(extra or {})}


def _changed(m: dict[str, Any], sw: Sweep) -> str:
    """The inputs whose digest differs from the manifest's (a manifest without them names none)."""
    was = m.get("inputs")
    if not isinstance(was, dict):
        return ""
    now = dict(sw.inputs)
    names = [k for k in {**was, **now} if was.get(k) != now.get(k)]
    return f": {', '.join(names)}" if names else ""


def _load_done(out: Path, sw: Sweep, cols: list[str], worst: _Worst) -> tuple[np.ndarray, int, int, int]:
    """Cases already in out/cases.csv (a torn last line is cut off)."""
    man = out / "manifest.json"
    if not man.is_file():
        raise ConfigError(f"{out}: nothing to resume (no manifest.json)")
    m = json.loads(man.read_text())
    if m.get("fingerprint") != sw.fingerprint or m.get("n_cases") != sw.n_cases:
        raise ConfigError(f"{out}: --resume: the sweep or the files it reads changed since this run"
                          f"{_changed(m, sw)} (fingerprint {m.get('fingerprint')} != {sw.fingerprint}); "
                          "use a new --out")
    csv_path = out / "cases.csv"
    data = csv_path.read_bytes() if csv_path.is_file() else b""
    if data and not data.endswith(b"\n"):
        with csv_path.open("r+b") as fh:
            fh.truncate(data.rfind(b"\n") + 1)
    done = np.zeros(sw.n_cases, dtype=bool)
    n_pass = n_failed = 0
    if csv_path.is_file() and csv_path.stat().st_size:
        with csv_path.open(newline="") as fh:
            header = next(csv.reader(fh), [])
        if header != cols:
            raise ConfigError(f"{csv_path}: --resume: columns differ from this sweep's")
        for row in read_rows(csv_path):
            done[int(row["case"])] = True
            n_pass += bool(row["pass"])
            n_failed += row["status"] != "ok"
            worst.push(row)
    return done, int(done.sum()), n_pass, n_failed


def run(sw: Sweep, out: Path, executor: str = "pool", workers: int | None = None,
        scheduler: str | None = None,
        resume: bool = False, progress: bool = True, chunk: int | None = None,
        indices: Sequence[int] | None = None, stream: Any = None) -> Outcome:
    """Run every case of ``sw`` not yet in ``out`` (resume) and write the tables."""
    cols = columns(sw)
    out.mkdir(parents=True, exist_ok=True)
    worst = _Worst()
    if resume:
        done, n_done0, n_pass, n_failed = _load_done(out, sw, cols, worst)
    else:
        done, n_done0, n_pass, n_failed = np.zeros(sw.n_cases, dtype=bool), 0, 0, 0
        (out / "cases.csv").write_text(",".join(cols) + "\n")
        for f in ("cases.jsonl", "summary.json"):
            (out / f).unlink(missing_ok=True)
    (out / "manifest.json").write_text(json.dumps(_manifest(sw, "running"), indent=2) + "\n")
    todo = [i for i in (indices if indices is not None else range(sw.n_cases)) if not done[i]]
    size = chunk or sw.chunk
    chunks = [sw.cases(todo[s:s + size]) for s in range(0, len(todo), size)]
    total = len(todo) + n_done0 if indices is None else len(indices)
    n_done = n_done0
    prog = Progress(total, f"sweep {sw.name}", stream=stream, enabled=progress, done0=n_done0)
    ex = make_executor(executor, workers, scheduler)
    t0 = time.monotonic()
    interrupted = False
    try:
        with (out / "cases.csv").open("a", newline="") as fh:
            wr = csv.writer(fh, lineterminator="\n")
            try:
                for rows in run_chunks(ex, plan_of(sw), chunks):
                    for r in rows:
                        wr.writerow([_fmt(r.get(c)) for c in cols])
                        n_pass += bool(r["pass"])
                        n_failed += r["status"] != "ok"
                        worst.push(r)
                    fh.flush()
                    n_done += len(rows)
                    prog.update(n_done)
            except KeyboardInterrupt:
                interrupted = True
    finally:
        ex.close()
    wall = time.monotonic() - t0
    prog.close(n_done)
    new = n_done - n_done0
    res = Outcome(out, sw.n_cases, n_done, n_pass, n_failed, wall, new / wall if wall > 0 else 0.0, ex.name,
                  ex.workers, interrupted, worst.rows())
    state = "interrupted" if interrupted else ("complete" if n_done == sw.n_cases else "partial")
    (out / "manifest.json").write_text(json.dumps(_manifest(sw, state, {"n_done": n_done}), indent=2) + "\n")
    if not interrupted:
        _write_jsonl(out)
        summary = {"name": sw.name, "sweep": str(sw.path), "n_cases": sw.n_cases, "n_done": n_done,
                   "n_pass": n_pass, "n_fail": n_done - n_pass, "n_failed_to_run": n_failed,
                   "wall_s": wall, "cases_per_s": res.rate, "executor": ex.name, "workers": ex.workers,
                   "worst": [_json_row(r) for r in res.worst]}
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return res


def _json_row(r: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}


def _write_jsonl(out: Path) -> None:
    with (out / "cases.jsonl").open("w") as fh:
        for r in read_rows(out / "cases.csv"):
            r["pass"] = bool(r["pass"])
            fh.write(json.dumps(_json_row(r)) + "\n")


def interrupted_message(sw_path: str, out: Path, res: Outcome) -> str:
    return (f"rig sweep: interrupted: {res.n_done}/{res.n_cases} cases kept in {out / 'cases.csv'}; "
            f"resume with: rig sweep {sw_path} --out {out} --resume")

