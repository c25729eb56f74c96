"""The HIL harness: starts the plant and the controller on a CAN interface, plays the
references, records the whole bus, and stops everything it started on every exit path.

One run (:func:`run_bus`):

1. open a raw CAN socket on the interface (it records from before anyone speaks);
2. start the plant emulator (``python -m plant_py``) and wait for its boot-up frames;
3. start the C controller (``actuator_controller --cycles N``);
4. on every SYNC(k) send Reference(k) for every channel; record every frame;
5. when the controller exits (or anything fails, or Ctrl-C), stop the plant, write the
   MCAP, and return what happened.

The harness is a passive bus participant apart from the references: the controller does
not know whether the other side is the emulator or real drives.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from protocol import N_CHANNELS, ProtocolError, protocol
from rig.bus.canif import check_interface
from rig.errors import ConfigError, ProcessError, RigError
from rig.paths import REPO
from rig.record.mcapfile import Recorder

DEFAULT_CONTROLLER = Path(os.environ.get("ACTUATOR_BUILD_DIR", REPO / "build" / "controller_c")) / \
    "actuator_controller"

_CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame
_CAN_EFF_FLAG = 0x80000000
_CAN_SFF_MASK = 0x7FF
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """preexec_fn: the child gets SIGTERM if the harness dies (even by SIGKILL): no strays."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class Progress:
    """One-line progress on stderr: which case of how many, cycles done. At most 1 line/s."""

    def __init__(self, stream: IO[str] | None = None, quiet: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = self.stream.isatty()
        self.prefix = ""
        self._last = 0.0

    def case(self, i: int, n: int, name: str) -> None:
        self.prefix = f"[{i}/{n}] {name}"
        self.say("starting")

    def say(self, text: str) -> None:
        if not self.quiet:
            print(f"{self.prefix}: {text}", file=self.stream, flush=True)

    def cycles(self, k: int, n: int, force: bool = False) -> None:
        now = time.monotonic()
        if self.quiet or (not force and now - self._last < (0.5 if self.tty else 2.0)):
            return
        self._last = now
        msg = f"{self.prefix}: cycle {k}/{n} ({100.0 * k / max(n, 1):.0f} %)"
        if self.tty:
            print("\r" + msg, file=self.stream, end="\n" if force else "", flush=True)
        else:
            print(msg, file=self.stream, flush=True)


@dataclass
class RunSpec:
    """Everything one bus run needs (built from a scenario by rig.run)."""

    name: str
    interface: str
    mode: str  # "lockstep" | "realtime"
    dt_s: float
    cycles: int
    controller_config: Path
    node_ids: Sequence[int]
    references_rad_s: np.ndarray  # [cycles, 4]: Reference(k) carries row k-1
    out_dir: Path
    plant_scenario: Path | None = None  # TOML with a [plant] table
    plant_integrator: str | None = None
    controller_bin: Path = DEFAULT_CONTROLLER
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    boot_timeout_s: float = 90.0  # Python start-up in the emulated VM is slow
    kill: tuple[str, int] | None = None  # test hook: ("plant"|"controller", at cycle k) -> SIGKILL


@dataclass
class BusRun:
    spec: RunSpec
    frames: list[tuple[int, int, bytes, bool]]
    mcap_path: Path
    cycles_done: int
    wall_s: float
    controller_rc: int | None
    plant_rc: int | None
    controller_stats: dict[str, Any] | None
    plant_stats: dict[str, Any] | None
    error: str | None
    interrupted: bool = False


def _open_socket(iface: str, only_ids: Sequence[int]) -> socket.socket:
    """Non-blocking raw CAN socket on iface that receives only the given 11-bit IDs."""
    check_interface(iface)
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    filt = b"".join(struct.pack("=II", i, _CAN_SFF_MASK | _CAN_EFF_FLAG) for i in only_ids)
    s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, filt)
    s.bind((iface,))
    s.setblocking(False)
    return s


def _last_json_line(path: Path) -> dict[str, Any] | None:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.startswith("{")]
    except OSError:
        return None
    for ln in reversed(lines):
        with contextlib.suppress(json.JSONDecodeError):
            obj = json.loads(ln)
            if isinstance(obj, dict):
                return obj
    return None


def _tail(path: Path, n: int = 8) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def _stop(proc: subprocess.Popen[bytes] | None, grace_s: float) -> int | None:
    """SIGTERM, wait, SIGKILL: the process is gone when this returns."""
    if proc is None:
        return None
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            proc.wait()
    return proc.returncode


class _Interrupted(Exception):
    pass


def run_bus(spec: RunSpec, progress: Progress | None = None) -> BusRun:
    """Run one scenario over the bus. Never leaves a process behind; always writes the MCAP."""
    prog = progress or Progress(quiet=True)
    p = protocol()
    out = spec.out_dir
    out.mkdir(parents=True, exist_ok=True)
    if not spec.controller_bin.exists():
        raise RigError(f"controller binary {spec.controller_bin} not found: build it with "
                       "`cmake -S controller_c -B build/controller_c -G Ninja && "
                       "cmake --build build/controller_c` (scripts/setup.sh does it)")
    hb_ids = {p.frame_id("heartbeat", n): n for n in spec.node_ids}
    ref_codec = p.kinds["reference"]
    ref_ids = [p.frame_id("reference", n) for n in spec.node_ids]
    refs = np.asarray(spec.references_rad_s, dtype=float)
    if refs.ndim != 2 or refs.shape[1] < len(spec.node_ids):
        raise RigError(f"references: [cycles, {len(spec.node_ids)}] expected, got {refs.shape}")
    # The reference table in raw LSBs, scaled and range-checked by the DBC codec (single source).
    try:
        raw_rows = [[ref_codec.fmt.unpack(ref_codec.pack(float(v), 1))[0] for v in row[: len(spec.node_ids)]]
                    for row in refs]
    except ProtocolError as exc:
        bad = np.argwhere(~(np.abs(refs[:, : len(spec.node_ids)]) <= ref_codec.maxs[0]))
        where = f" (cycle {bad[0][0] + 1}, channel {bad[0][1] + 1})" if len(bad) else ""
        raise ConfigError(f"{spec.name}: reference velocity out of the bus range{where}: {exc}") from None
    refs_bin = out / "references.bin"
    with open(refs_bin, "wb") as fh:
        fh.write(b"RIGREFS1" + struct.pack("<II", len(raw_rows), len(spec.node_ids)))
        fh.write(np.asarray(raw_rows, dtype="<i4").tobytes())

    # Only heartbeats reach the harness's own socket: it watches the plant boot, then closes it.
    # The per-frame work of the run (references on SYNC, recording) is rig_host's, in C.
    sock: socket.socket | None = _open_socket(spec.interface, list(hb_ids))
    canlog = out / "recording.canlog"
    rec = Recorder(out / "recording.mcap", metadata=dict(spec.metadata), tx_ids=frozenset(ref_ids))
    plant: subprocess.Popen[bytes] | None = None
    ctrl: subprocess.Popen[bytes] | None = None
    host: subprocess.Popen[bytes] | None = None
    host_out = b""
    logs: list[IO[bytes]] = []
    error: str | None = None
    interrupted = False
    k = 0
    t_start = time.monotonic()
    old_handlers: dict[int, Any] = {}

    def on_signal(signum: int, _frame: object) -> None:
        raise _Interrupted(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):  # not in the main thread: leave handlers alone
            old_handlers[sig] = signal.signal(sig, on_signal)

    def host_lines() -> list[str]:
        """Complete lines rig_host has printed since the last call (non-blocking)."""
        nonlocal host_out
        assert host is not None and host.stdout is not None
        with contextlib.suppress(BlockingIOError, TypeError):
            chunk = os.read(host.stdout.fileno(), 65536)
            host_out += chunk
        *lines, host_out = host_out.split(b"\n")
        return [ln.decode(errors="replace") for ln in lines]

    try:
        host_bin = spec.controller_bin.parent / "rig_host"
        if not host_bin.exists():
            raise RigError(f"{host_bin} not found: build controller_c (scripts/setup.sh does it)")
        host_log = open(out / "rig_host.log", "wb")  # noqa: SIM115 (closed in finally)
        logs.append(host_log)
        host = subprocess.Popen([str(host_bin), "--interface", spec.interface, "--canlog", str(canlog),
                                 "--refs", str(refs_bin), "--nodes", ",".join(str(n) for n in spec.node_ids),
                                 "--progress-every", "10"],
                                stdout=subprocess.PIPE, stderr=host_log, cwd=REPO,
                                preexec_fn=_die_with_parent)
        assert host.stdout is not None
        if host.stdout.readline().strip() != b"READY":
            raise ProcessError(f"rig_host failed to start: {_tail(out / 'rig_host.log')}")
        os.set_blocking(host.stdout.fileno(), False)

        plant_cmd = [sys.executable, "-m", "plant_py", "--interface", spec.interface, "--mode", spec.mode,
                     "--dt", repr(spec.dt_s), "--nodes", ",".join(str(n) for n in spec.node_ids),
                     "--idle-exit-s", "20", "--stats-json", str(out / "plant_stats.json")]
        if spec.plant_scenario is not None:
            plant_cmd += ["--scenario", str(spec.plant_scenario)]
        if spec.plant_integrator is not None:
            plant_cmd += ["--integrator", spec.plant_integrator]
        plant_log = open(out / "plant.log", "wb")  # noqa: SIM115 (closed in finally)
        logs.append(plant_log)
        prog.say("starting plant emulator")
        plant = subprocess.Popen(plant_cmd, stdout=plant_log, stderr=subprocess.STDOUT, cwd=REPO,
                                 preexec_fn=_die_with_parent)
        booted: set[int] = set()
        assert sock is not None
        deadline = time.monotonic() + spec.boot_timeout_s
        while len(booted) < len(spec.node_ids):
            if plant.poll() is not None:
                raise ProcessError(f"plant emulator exited with status {plant.returncode} before boot-up:\n"
                                   + _tail(out / "plant.log"))
            if time.monotonic() > deadline:
                raise ProcessError(f"plant emulator sent no boot-up within {spec.boot_timeout_s} s "
                                   f"(heard nodes {sorted(booted)}):\n" + _tail(out / "plant.log"))
            if not select.select([sock], [], [], 0.2)[0]:
                continue
            with contextlib.suppress(BlockingIOError):
                while True:
                    raw = sock.recv(16)
                    cid = _CAN_FRAME.unpack(raw)[0] & _CAN_SFF_MASK
                    if cid in hb_ids and raw[4] == 1:
                        booted.add(hb_ids[cid])
        sock.close()
        sock = None

        ctrl_cmd = [str(spec.controller_bin), "--config", str(spec.controller_config), "--interface",
                    spec.interface, "--mode", spec.mode, "--cycles", str(spec.cycles),
                    "--stats-json", str(out / "controller_stats.json")]
        ctrl_log = open(out / "controller.log", "wb")  # noqa: SIM115
        logs.append(ctrl_log)
        prog.say(f"plant up; starting controller ({spec.mode}, {spec.cycles} cycles)")
        ctrl = subprocess.Popen(ctrl_cmd, stdout=ctrl_log, stderr=subprocess.STDOUT, cwd=REPO,
                                preexec_fn=_die_with_parent)
        t_start = time.monotonic()
        kill = spec.kill
        while True:
            for ln in host_lines():
                if ln.startswith("cycle "):
                    k = int(ln.split()[1])
            if kill is not None and k >= kill[1]:
                victim = plant if kill[0] == "plant" else ctrl
                prog.say(f"test hook: SIGKILL to {kill[0]} at cycle {k}")
                victim.kill()
                kill = None
            if ctrl.poll() is not None:
                break
            if plant.poll() is not None:
                error = f"plant emulator died (status {plant.returncode}) at cycle {k}"
                break
            if host.poll() is not None:
                error = (f"rig_host died (status {host.returncode}) at cycle {k}: "
                         f"{_tail(out / 'rig_host.log')}")
                break
            prog.cycles(k, spec.cycles)
            time.sleep(0.02)
    except _Interrupted as exc:
        interrupted = True
        error = f"interrupted by {exc}"
    except (RigError, OSError) as exc:
        error = str(exc)
    finally:
        wall_s = time.monotonic() - t_start
        ctrl_rc = _stop(ctrl, 5.0)
        plant_rc = _stop(plant, 10.0)
        if sock is not None:
            sock.close()
        # Everything sent is queued at rig_host now (the controller's 0 V shutdown frames too): on
        # SIGTERM it drains its socket, writes its statistics and exits.
        time.sleep(0.05)
        host_rc = _stop(host, 30.0)
        host_stats: dict[str, Any] | None = None
        if host is not None and host.stdout is not None:
            os.set_blocking(host.stdout.fileno(), True)
            host_out += host.stdout.read()
            host.stdout.close()
            for ln in host_out.decode(errors="replace").splitlines():
                if ln.startswith("{"):
                    with contextlib.suppress(json.JSONDecodeError):
                        host_stats = json.loads(ln)
        for log in logs:
            log.close()
        for signum, h in old_handlers.items():
            signal.signal(signum, h)
        if canlog.exists():
            rec.load_canlog(canlog)
        k = sum(1 for _t, raw in rec.raw if raw[4] == 1 and (raw[0] | raw[1] << 8) == p.sync.frame_id
                and not raw[3] & 0xE0) or k
        if host_rc not in (0, None) and error is None:
            error = f"rig_host exited with status {host_rc}: {_tail(out / 'rig_host.log')}"
        if host_stats and host_stats.get("dropped") and error is None:
            error = f"the recording dropped {host_stats['dropped']} frames (receive buffer overflow)"
        rec.metadata.setdefault("run", {}).update({"cycles_done": str(k), "wall_s": f"{wall_s:.3f}",
                                                   "rig_host": json.dumps(host_stats)})
        rec.finish()
        if host_stats is not None:
            (out / "rig_host_stats.json").write_text(json.dumps(host_stats) + "\n")
    ctrl_stats = _last_json_line(out / "controller.log")
    plant_stats = _last_json_line(out / "plant.log")
    if error is None and ctrl_rc not in (0, None):
        error = f"controller exited with status {ctrl_rc}:\n{_tail(out / 'controller.log')}"
    if interrupted:
        raise KeyboardInterrupt(error)
    return BusRun(spec=spec, frames=rec.frames, mcap_path=rec.mcap_path, cycles_done=k, wall_s=wall_s,
                  controller_rc=ctrl_rc, plant_rc=plant_rc, controller_stats=ctrl_stats,
                  plant_stats=plant_stats, error=error, interrupted=interrupted)


@dataclass
class CycleData:
    """Per-cycle arrays extracted from a recording; row k-1 is SYNC(k), t = (k-1)·dt."""

    counts: np.ndarray  # [K, 4] int64, NaN-free; missing -> previous value
    w_true_rad_s: np.ndarray  # [K, 4], NaN where the emulator sent no truth
    a_true_rad_s2: np.ndarray
    u_V: np.ndarray  # [K, 4] command computed for cycle k (NaN if missing)
    w_ref_rad_s: np.ndarray  # [K, 4] as sent on the bus (NaN if missing)
    fb_missing: np.ndarray  # [K, 4] bool
    sync_t_ns: np.ndarray  # [K]
    fb_bytes: list[bytes]  # per cycle: concatenated feedback+truth+command payloads, for bit-exact checks

    @property
    def cycles(self) -> int:
        return len(self.sync_t_ns)


def extract_cycles(frames: Sequence[tuple[int, int, bytes, bool]], node_ids: Sequence[int],
                   lookback: int = 3) -> CycleData:
    """Per-cycle arrays from a recording in bus order.

    Feedback, commands and references carry the SYNC counter of their cycle: each is matched to
    the most recent cycle (within `lookback` SYNCs, so a frame that arrives late in real-time mode
    is still placed right) with that counter. Truth has no counter: it is sent just before the
    same node's Feedback and takes that Feedback's cycle; when that Feedback never comes (a
    dropped-feedback fault), the cycle in which it arrived.
    """
    p = protocol()
    node_to_ch = {n: i for i, n in enumerate(node_ids)}
    rows: list[dict[str, Any]] = []
    fb_c, cmd_c, truth_c, ref_c = (p.kinds[x] for x in ("feedback", "command", "truth", "reference"))
    pending_truth: dict[int, tuple[float, float, bytes, dict[str, Any]]] = {}

    def settle(ch: int) -> None:
        tr = pending_truth.pop(ch, None)
        if tr is not None and ch not in tr[3]["w"]:
            tr[3]["w"][ch], tr[3]["a"][ch] = tr[0], tr[1]

    def row_for(counter: int) -> dict[str, Any] | None:
        for r in reversed(rows[-lookback:]):
            if r["counter"] == counter:
                return r
        return None

    for t_ns, cid, data, _tx in frames:
        cls = p.classify(cid)
        if cls is None:
            continue
        kind, node = cls
        if kind == "sync":
            if len(data) == 1:
                rows.append({"t": t_ns, "counter": data[0], "counts": {}, "w": {}, "a": {}, "ref": {},
                             "u": {}, "bytes": []})
            continue
        ch = node_to_ch.get(node)
        if ch is None or not rows:
            continue
        try:
            if kind == "truth":
                w_t, a_t = truth_c.unpack(data)
                settle(ch)  # the previous one had no feedback after it (dropped): keep its cycle
                pending_truth[ch] = (w_t, a_t, data, rows[-1])
            elif kind == "feedback":
                n_counts, _status, ctr = fb_c.unpack(data)
                r = row_for(int(ctr))
                if r is None:
                    continue
                r["counts"][ch] = int(n_counts)
                r["bytes"].append(bytes([0x18, ch]) + data)
                tr = pending_truth.pop(ch, None)
                if tr is not None:
                    r["w"][ch], r["a"][ch] = tr[0], tr[1]
                    r["bytes"].append(bytes([0x28, ch]) + tr[2])
            elif kind == "command":
                volts, ctr, _flags = cmd_c.unpack(data)
                r = row_for(int(ctr))
                if r is not None and ch not in r["u"]:
                    r["u"][ch] = volts
                    r["bytes"].append(bytes([0x20, ch]) + data)
            elif kind == "reference":
                w_r, ctr = ref_c.unpack(data)
                r = row_for(int(ctr))
                if r is not None:
                    r["ref"][ch] = w_r
        except ValueError:
            continue  # malformed (wrong length): the controller and plant count these
    for ch in list(pending_truth):
        settle(ch)
    n = len(rows)
    counts = np.zeros((n, N_CHANNELS), dtype=np.int64)
    w = np.full((n, N_CHANNELS), np.nan)
    a = np.full((n, N_CHANNELS), np.nan)
    u = np.full((n, N_CHANNELS), np.nan)
    wr = np.full((n, N_CHANNELS), np.nan)
    miss = np.zeros((n, N_CHANNELS), dtype=bool)
    last = [0] * N_CHANNELS
    for i, r in enumerate(rows):
        for c in range(N_CHANNELS):
            if c in r["counts"]:
                last[c] = r["counts"][c]
            else:
                miss[i, c] = True
            counts[i, c] = last[c]
            w[i, c] = r["w"].get(c, np.nan)
            a[i, c] = r["a"].get(c, np.nan)
            wr[i, c] = r["ref"].get(c, np.nan)
            u[i, c] = r["u"].get(c, np.nan)
    return CycleData(counts=counts, w_true_rad_s=w, a_true_rad_s2=a, u_V=u, w_ref_rad_s=wr,
                     fb_missing=miss, sync_t_ns=np.array([r["t"] for r in rows], dtype=np.int64),
                     fb_bytes=[b"".join(r["bytes"]) for r in rows])
