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

from protocol import HB_BOOTUP, N_CHANNELS, next_sync_counter, protocol
from rig.canif import check_interface
from rig.errors import ProcessError, RigError
from rig.recording import Recorder

REPO = Path(__file__).resolve().parent.parent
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
            end = "\n"
            print(f"{self.prefix}: {text}", file=self.stream, end=end, flush=True)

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


_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux value; SCM_TIMESTAMPNS is the same
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_TIMESPEC = struct.Struct("=qq")


def _open_socket(iface: str, only_id: int | None = None, timestamps: bool = False) -> socket.socket:
    """Raw CAN socket on iface; only_id sets a kernel filter for that one 11-bit ID."""
    check_interface(iface)
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    if only_id is not None:
        s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, struct.pack("=II", only_id, _CAN_SFF_MASK))
    else:
        # A deep receive buffer: the recorder may lag the bus for a while but must never drop a frame.
        try:
            s.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, 32 << 20)
        except OSError:
            with contextlib.suppress(OSError):
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 32 << 20)
    if timestamps:
        s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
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
    sync_id = p.sync.frame_id
    hb_ids = {p.frame_id("heartbeat", n): n for n in spec.node_ids}
    ref_codec = p.kinds["reference"]
    ref_ids = [p.frame_id("reference", n) for n in spec.node_ids]
    refs = np.asarray(spec.references_rad_s, dtype=float)
    # Two sockets: one sees only SYNC and answers it with the references at once (it is on the
    # lock-step critical path); the other records every frame, the references included (frames
    # of one socket reach the process's other sockets), in true bus order with kernel timestamps.
    # The recorder may lag behind the bus; it catches up whenever the SYNC socket is idle.
    sync_sock = _open_socket(spec.interface, only_id=sync_id)
    rec_sock = _open_socket(spec.interface, timestamps=True)
    rec = Recorder(out / "recording.mcap", metadata=dict(spec.metadata), tx_ids=frozenset(ref_ids))
    zero_row = np.zeros(N_CHANNELS)

    def ref_frames(k: int, counter: int) -> list[bytes]:
        row = refs[k - 1] if 1 <= k <= len(refs) else zero_row
        return [_CAN_FRAME.pack(ref_ids[c], ref_codec.length, ref_codec.pack(float(row[c]), counter))
                for c in range(len(ref_ids))]

    plant: subprocess.Popen[bytes] | None = None
    ctrl: subprocess.Popen[bytes] | None = None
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

    anc_size = socket.CMSG_SPACE(_TIMESPEC.size)
    add_raw = rec.add_raw
    recvmsg = rec_sock.recvmsg

    def record_pending(max_frames: int) -> int:
        """Move up to max_frames queued frames from the recording socket into the recorder."""
        n = 0
        while n < max_frames:
            try:
                raw, anc, _flags, _addr = recvmsg(16, anc_size)
            except BlockingIOError:
                break
            n += 1
            if len(raw) != _CAN_FRAME.size:
                continue  # not a classic CAN frame (a read of the wrong size): ignored
            t_ns = 0
            for level, typ, data in anc:
                if level == socket.SOL_SOCKET and typ == _SO_TIMESTAMPNS and len(data) >= 16:
                    sec, nsec = _TIMESPEC.unpack_from(data)
                    t_ns = sec * 1_000_000_000 + nsec
            add_raw(t_ns or time.time_ns(), raw)
        return n

    booted: set[int] = set()

    def note_boot(upto: int) -> None:
        for _t, raw in rec.raw[upto:]:
            cid, data = _CAN_FRAME.unpack(raw)[0] & _CAN_SFF_MASK, raw[8:9]
            n = hb_ids.get(cid)
            if n is not None and data in (bytes([HB_BOOTUP]), b"\x7f", b"\x05"):
                booted.add(n)

    try:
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
        deadline = time.monotonic() + spec.boot_timeout_s
        while len(booted) < len(spec.node_ids):
            if plant.poll() is not None:
                raise ProcessError(f"plant emulator exited with status {plant.returncode} before boot-up:\n"
                                   + _tail(out / "plant.log"))
            if time.monotonic() > deadline:
                raise ProcessError(f"plant emulator sent no boot-up within {spec.boot_timeout_s} s "
                                   f"(heard nodes {sorted(booted)}):\n" + _tail(out / "plant.log"))
            select.select([rec_sock], [], [], 0.2)
            before = len(rec.raw)
            record_pending(1000)
            note_boot(before)

        ctrl_cmd = [str(spec.controller_bin), "--config", str(spec.controller_config), "--interface",
                    spec.interface, "--mode", spec.mode, "--cycles", str(spec.cycles),
                    "--stats-json", str(out / "controller_stats.json")]
        ctrl_log = open(out / "controller.log", "wb")  # noqa: SIM115
        logs.append(ctrl_log)
        prog.say(f"plant up; starting controller ({spec.mode}, {spec.cycles} cycles)")
        ctrl = subprocess.Popen(ctrl_cmd, stdout=ctrl_log, stderr=subprocess.STDOUT, cwd=REPO,
                                preexec_fn=_die_with_parent)
        t_start = time.monotonic()
        expect_counter = 1
        kill = spec.kill
        sync_recv = sync_sock.recv
        sync_send = sync_sock.send
        rlist = [sync_sock, rec_sock]

        while True:
            try:
                raw = sync_recv(16)
            except BlockingIOError:
                if record_pending(64):
                    continue
                if ctrl.poll() is not None:
                    break
                if plant.poll() is not None:
                    error = f"plant emulator died (status {plant.returncode}) at cycle {k}"
                    break
                prog.cycles(k, spec.cycles)
                rec.flush_if_due()
                select.select(rlist, [], [], 0.05)
                continue
            if len(raw) != _CAN_FRAME.size or raw[4] != 1:
                continue  # a SYNC of the wrong length is the controller's business, not ours
            counter = raw[8]
            k += 1
            for fr in ref_frames(k, counter):
                sync_send(fr)
            if counter != expect_counter:
                prog.say(f"SYNC counter {counter} where {expect_counter} was expected (cycle {k})")
            expect_counter = next_sync_counter(counter)
            if kill is not None and k >= kill[1]:
                victim = plant if kill[0] == "plant" else ctrl
                prog.say(f"test hook: SIGKILL to {kill[0]} at cycle {k}")
                victim.kill()
                kill = None
        prog.cycles(k, spec.cycles, force=True)
    except _Interrupted as exc:
        interrupted = True
        error = f"interrupted by {exc}"
    except (RigError, OSError) as exc:
        error = str(exc)
    finally:
        wall_s = time.monotonic() - t_start
        ctrl_rc = _stop(ctrl, 5.0)
        plant_rc = _stop(plant, 10.0)
        # Everything sent is in the socket now (the controller's 0 V shutdown frames too).
        with contextlib.suppress(OSError):
            while record_pending(100000):
                pass
        sync_sock.close()
        rec_sock.close()
        for fh in logs:
            fh.close()
        for signum, h in old_handlers.items():
            signal.signal(signum, h)
        rec.metadata.setdefault("run", {}).update({"cycles_done": str(k), "wall_s": f"{wall_s:.3f}"})
        rec.finish()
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
    same node's Feedback and takes that Feedback's cycle.
    """
    p = protocol()
    node_to_ch = {n: i for i, n in enumerate(node_ids)}
    rows: list[dict[str, Any]] = []
    fb_c, cmd_c, truth_c, ref_c = (p.kinds[x] for x in ("feedback", "command", "truth", "reference"))
    pending_truth: dict[int, tuple[float, float, bytes]] = {}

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
                pending_truth[ch] = (w_t, a_t, data)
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
