"""CAN protocol of the rig, loaded from the one DBC file beside this module.

Every frame ID, layout and scaling comes from ``actuator.dbc``. cantools is the
reference codec; :class:`FrameCodec` is a fast ``struct`` codec *derived from
the DBC at import time* for the 50 Hz hot paths (cantools costs tens of µs per
frame, which matters inside the emulated VM). Per-node messages follow the
CANopen pre-defined connection set: ``frame_id = base + node_id``, the base
taken from the node-1 message of the DBC.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cantools

DBC_PATH = Path(__file__).with_name("actuator.dbc")
VECTORS_PATH = Path(__file__).with_name("test_vectors.txt")

N_CHANNELS = 4  # the DBC's per-node messages: Command_Node1..4, Reference_Ch1..4
NODE_ID_MAX = 127  # CiA 301: node IDs 1..127
SYNC_COUNTER_MAX = 240  # CiA 301: counter runs 1..240 and wraps to 1
CMD_VOLTAGE_MAX_V = 200  # CMD_Voltage range [-200|200] V in the DBC
RUN_MODES = ("lockstep", "realtime")  # the two timing modes of the bus contract (docs/architecture.md)

# Status / flag bits. They are documented in the DBC comments of FB_Status and
# CMD_Flags; the C side has the same values (and the ones above) in
# controller_c/src/proto_bits.h.
FB_LOWER_STOP = 1 << 0
FB_UPPER_STOP = 1 << 1
FB_STUCK = 1 << 2
FB_FAULT = 1 << 3
FB_CMD_MISSING = 1 << 4
CMD_SATURATED = 1 << 0
CMD_FB_MISSING = 1 << 1
CMD_REF_MISSING = 1 << 2
CMD_SHUTDOWN = 1 << 3
CMD_FAULTED = 1 << 4  # channel faulted by the controller's supervision: 0 V (docs/faults.md)
# CiA 301 emergency error codes the controller sends from its own node (docs/faults.md).
EMCY_CODE_RESET = 0x0000
EMCY_CODE_FB_MISSING = 0x8100
EMCY_CODE_HEARTBEAT = 0x8130

# CiA 301 NMT states and commands.
NMT_START = 0x01
NMT_STOP = 0x02
NMT_PREOP = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMM = 0x82
HB_BOOTUP = 0x00
HB_STOPPED = 0x04
HB_OPERATIONAL = 0x05
HB_PREOP = 0x7F


class ProtocolError(ValueError):
    """A frame that does not fit the DBC (wrong length, value out of range)."""


_INT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
              (32, False): "I", (32, True): "i"}


@dataclass(frozen=True)
class FrameCodec:
    """Fast pack/unpack of one message layout, built from its DBC definition."""

    name: str
    frame_id: int  # for per-node kinds: the node-1 ID; see Protocol.frame_id()
    length: int
    signals: tuple[str, ...]
    scales: tuple[float, ...]
    mins: tuple[float, ...]
    maxs: tuple[float, ...]
    is_float: tuple[bool, ...]
    fmt: struct.Struct

    def pack(self, *values: float) -> bytes:
        """Physical values (in DBC signal order) to the frame's bytes."""
        if len(values) != len(self.signals):
            raise ProtocolError(f"{self.name}: {len(self.signals)} values expected, got {len(values)}")
        raw: list[float | int] = []
        for v, name, scale, lo, hi, isf in zip(values, self.signals, self.scales, self.mins,
                                                self.maxs, self.is_float, strict=True):
            if not (lo <= v <= hi):  # also rejects NaN
                raise ProtocolError(f"{self.name}.{name}={v!r} outside [{lo}, {hi}]")
            raw.append(float(v) if isf else int(round(v / scale)))
        return self.fmt.pack(*raw)

    def unpack(self, data: bytes) -> tuple[float, ...]:
        """Bytes to physical values; a wrong length raises ProtocolError."""
        if len(data) != self.length:
            raise ProtocolError(f"{self.name}: {len(data)} bytes, DBC says {self.length}")
        raw = self.fmt.unpack(data)
        return tuple(r if s == 1 and not f else r * s if not f else r
                     for r, s, f in zip(raw, self.scales, self.is_float, strict=True))

    def unpack_raw(self, data: bytes) -> tuple[int | float, ...]:
        """Bytes to raw (unscaled) values; a wrong length raises ProtocolError."""
        if len(data) != self.length:
            raise ProtocolError(f"{self.name}: {len(data)} bytes, DBC says {self.length}")
        return self.fmt.unpack(data)


def _codec(msg: cantools.database.can.Message) -> FrameCodec:
    codes = "<"
    pos = 0
    sigs = sorted(msg.signals, key=lambda s: s.start)
    for s in sigs:
        if s.byte_order != "little_endian" or s.start != pos or s.start % 8:
            raise ProtocolError(f"{msg.name}.{s.name}: fast codec needs byte-aligned little-endian signals")
        if s.is_float:
            if s.length != 32:
                raise ProtocolError(f"{msg.name}.{s.name}: only float32 supported")
            codes += "f"
        else:
            codes += _INT_CODES[(s.length, s.is_signed)]
        pos += s.length
    pad = msg.length * 8 - pos
    codes += "x" * (pad // 8)
    fmt = struct.Struct(codes)
    if fmt.size != msg.length:
        raise ProtocolError(f"{msg.name}: layout is {fmt.size} bytes, DBC length {msg.length}")
    return FrameCodec(
        name=msg.name, frame_id=msg.frame_id, length=msg.length,
        signals=tuple(s.name for s in sigs), scales=tuple(float(s.scale) for s in sigs),
        mins=tuple(float(s.minimum) if s.minimum is not None else -float("inf") for s in sigs),
        maxs=tuple(float(s.maximum) if s.maximum is not None else float("inf") for s in sigs),
        is_float=tuple(bool(s.is_float) for s in sigs), fmt=fmt,
    )


# Kinds of per-node message: DBC name prefix (the node-1 message is "<prefix>1").
PER_NODE = {"emcy": "EMCY_Node", "feedback": "Feedback_Node", "command": "Command_Node",
            "truth": "Truth_Node", "reference": "Reference_Ch", "heartbeat": "Heartbeat_Node"}


class Protocol:
    """The rig's messages: cantools database plus fast codecs and ID arithmetic."""

    def __init__(self, dbc_path: Path = DBC_PATH) -> None:
        db = cantools.database.load_file(str(dbc_path))
        if not isinstance(db, cantools.database.can.Database):
            raise ProtocolError(f"{dbc_path}: not a CAN database")
        self.db = db
        self.nmt = _codec(self.db.get_message_by_name("NMT"))
        self.sync = _codec(self.db.get_message_by_name("SYNC"))
        self.kinds: dict[str, FrameCodec] = {}
        self.bases: dict[str, int] = {}
        for kind, prefix in PER_NODE.items():
            c = _codec(self.db.get_message_by_name(prefix + "1"))
            self.kinds[kind] = c
            self.bases[kind] = c.frame_id - 1

    def frame_id(self, kind: str, node: int) -> int:
        """COB-ID of a per-node message: function-code base + node ID (1..127)."""
        if not 1 <= node <= NODE_ID_MAX:
            raise ProtocolError(f"node id {node} outside 1..{NODE_ID_MAX}")
        return self.bases[kind] + node

    def lsb(self, kind: str) -> float:
        """Physical value of one LSB of a per-node message's first signal (its DBC scale)."""
        return self.kinds[kind].scales[0]

    def classify(self, frame_id: int) -> tuple[str, int] | None:
        """(kind, node) of a frame ID, ('sync', 0) / ('nmt', 0), or None if unknown."""
        if frame_id == self.sync.frame_id:
            return ("sync", 0)
        if frame_id == self.nmt.frame_id:
            return ("nmt", 0)
        for kind, base in self.bases.items():
            node = frame_id - base
            if 1 <= node <= NODE_ID_MAX:
                return (kind, node)
        return None


@lru_cache(maxsize=1)
def protocol() -> Protocol:
    """The process-wide Protocol loaded from the shipped DBC."""
    return Protocol()


def next_sync_counter(counter: int) -> int:
    """CiA 301 SYNC counter successor: 1..240, wraps to 1."""
    return 1 if counter >= SYNC_COUNTER_MAX else counter + 1


def read_vectors(path: Path = VECTORS_PATH) -> list[tuple[str, int, bytes, dict[str, float]]]:
    """Shared golden vectors: (message name, frame id, bytes, physical signal values)."""
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        name, fid, hexdata, *sigs = line.split()
        values = {k: float(v) for k, v in (s.split("=", 1) for s in sigs)}
        out.append((name, int(fid, 16), bytes.fromhex(hexdata), values))
    return out
