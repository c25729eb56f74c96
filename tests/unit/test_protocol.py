"""The DBC is the single source: cantools, the fast codec and the generated C agree on golden bytes.

Golden bytes come from two places: protocol/test_vectors.txt (made by cantools from the DBC, so it
guards the codecs against each other) and protocol/hand_vectors.txt (derived by hand from the wire
format, which WIRE below writes out again; it guards the DBC itself: a wrong scale, width or ID
there is shared by cantools, the fast codec and the generated C, and only a hand vector sees it).
"""

from __future__ import annotations

import math
import struct
import subprocess
import tempfile
from pathlib import Path

import pytest

from protocol import (
    CODECS_PATH,
    PER_NODE,
    ProtocolError,
    gen_c,
    make_vectors,
    next_sync_counter,
    protocol,
    read_vectors,
)

REPO = Path(__file__).resolve().parents[2]
VECTORS = read_vectors()
HAND = read_vectors(REPO / "protocol" / "hand_vectors.txt")

# The wire format, written out here and not read from the DBC (docs/architecture.md, docs/reference.md §6):
# message name prefix -> (frame ID base: ID = base + node, or the fixed ID; little-endian struct
# layout; scale of each signal, None = float32 carried as is).
WIRE: dict[str, tuple[int, str, tuple[float | None, ...]]] = {
    "NMT": (0x000, "<BB", (1, 1)),  # command, node (0 = all)
    "SYNC": (0x080, "<B", (1,)),  # counter 1..240
    "Feedback_Node": (0x180, "<iHB", (1, 1, 1)),  # counts i32, status u16, sync counter u8
    "Command_Node": (0x200, "<iBB", (1e-3, 1, 1)),  # voltage i32 x 1 mV, sync counter, flags
    "Truth_Node": (0x280, "<ff", (None, None)),  # velocity, acceleration: float32
    "Reference_Ch": (0x680, "<iB", (1e-4, 1)),  # velocity i32 x 1e-4 rad/s, sync counter
    "Heartbeat_Node": (0x700, "<B", (1,)),  # NMT state
    "StepDone": (0x170, "<BB", (1, 1)),  # lock-step end of answer: SYNC counter, answered nodes (bit i)
}


def _wire(name: str) -> tuple[int, str, tuple[float | None, ...]]:
    """(frame ID, layout, scales) of a message from WIRE alone."""
    for prefix, (base, fmt, scales) in WIRE.items():
        if name == prefix:
            return base, fmt, scales
        if name.startswith(prefix) and name[len(prefix):].isdigit():
            return base + int(name[len(prefix):]), fmt, scales
    raise KeyError(name)


def test_hand_frames_written_out() -> None:
    """A few frames spelled out byte by byte, checked against the three codecs."""
    p = protocol()
    cmd = p.db.get_message_by_name("Command_Node1")
    # 1.234 V -> raw int32 1234 = 0x000004d2, little-endian d2 04 00 00; counter 5; flags 1
    assert cmd.frame_id == 0x201 and p.frame_id("command", 1) == 0x201
    assert cmd.encode({"CMD_Voltage": 1.234, "CMD_SyncCounter": 5, "CMD_Flags": 1}) == \
        bytes.fromhex("d20400000501")
    assert p.kinds["command"].pack(1.234, 5, 1) == bytes.fromhex("d20400000501")
    # 1000 counts -> e8 03 00 00, status 4 -> 04 00, counter 2 -> 02 (7 bytes)
    assert p.kinds["feedback"].pack(1000, 4, 2) == bytes.fromhex("e8030000040002")
    assert p.frame_id("feedback", 3) == 0x183
    # 10.5 rad/s -> raw 105000 = 0x00019a28 -> 28 9a 01 00, counter 9
    assert p.kinds["reference"].unpack(bytes.fromhex("289a010009")) == pytest.approx((10.5, 9))
    assert p.frame_id("reference", 2) == 0x682
    # SYNC is one byte, NMT two; truth is two float32
    assert (p.sync.frame_id, p.sync.length, p.nmt.frame_id, p.nmt.length) == (0x080, 1, 0x000, 2)
    assert p.kinds["truth"].pack(2.0, -0.5) == bytes.fromhex("00000040000000bf")
    assert (p.frame_id("truth", 4), p.frame_id("heartbeat", 4)) == (0x284, 0x704)


@pytest.mark.parametrize("name,fid,data,values", HAND, ids=[f"{v[0]}-{i}" for i, v in enumerate(HAND)])
def test_hand_vectors_follow_the_wire_format(name: str, fid: int, data: bytes,
                                             values: dict[str, float]) -> None:
    """The hand file agrees with WIRE (so a slip in either shows), independently of the DBC."""
    wid, fmt, scales = _wire(name)
    assert fid == wid
    raw = [v if sc is None else round(v / sc) for v, sc in zip(values.values(), scales, strict=True)]
    assert struct.pack(fmt, *raw) == data


@pytest.mark.parametrize("name,fid,data,values", HAND, ids=[f"{v[0]}-{i}" for i, v in enumerate(HAND)])
def test_cantools_and_fast_codec_match_hand_vectors(name: str, fid: int, data: bytes,
                                                    values: dict[str, float]) -> None:
    _check_cantools(name, fid, data, values)
    _check_fast_codec(name, fid, data, values)


def test_generated_c_codec_matches_golden_and_hand_vectors(c_build: Path) -> None:
    """controller_c/tests/test_codec.c over protocol/test_vectors.txt and protocol/hand_vectors.txt."""
    r = subprocess.run([str(c_build / "test_codec")], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{len(VECTORS)} golden vectors, {len(HAND)} hand vectors" in r.stdout


def test_vectors_file_is_current() -> None:
    assert (REPO / "protocol" / "test_vectors.txt").read_text() == make_vectors.render()


def _check_cantools(name: str, fid: int, data: bytes, values: dict[str, float]) -> None:
    msg = protocol().db.get_message_by_name(name)
    assert msg.frame_id == fid
    assert msg.encode(values, scaling=True, strict=True) == data
    decoded = msg.decode(data, decode_choices=False)
    for k, v in values.items():
        assert math.isclose(float(decoded[k]), v, rel_tol=0, abs_tol=1e-9), k


def _check_fast_codec(name: str, fid: int, data: bytes, values: dict[str, float]) -> None:
    p = protocol()
    cls = p.classify(fid)
    assert cls is not None
    kind, node = cls
    codec = {"sync": p.sync, "nmt": p.nmt, "step_done": p.step_done}.get(kind) or p.kinds[kind]
    if node:
        assert p.frame_id(kind, node) == fid
    assert codec.pack(*(values[s] for s in codec.signals)) == data
    for s, got in zip(codec.signals, codec.unpack(data), strict=True):
        assert math.isclose(got, values[s], rel_tol=0, abs_tol=1e-9), s


@pytest.mark.parametrize("name,fid,data,values", VECTORS, ids=[f"{v[0]}-{i}" for i, v in enumerate(VECTORS)])
def test_cantools_matches_golden_bytes(name: str, fid: int, data: bytes, values: dict[str, float]) -> None:
    _check_cantools(name, fid, data, values)


@pytest.mark.parametrize("name,fid,data,values", VECTORS, ids=[f"{v[0]}-{i}" for i, v in enumerate(VECTORS)])
def test_fast_codec_matches_golden_bytes(name: str, fid: int, data: bytes, values: dict[str, float]) -> None:
    _check_fast_codec(name, fid, data, values)


def test_per_node_messages_share_one_layout() -> None:
    db = protocol().db
    for prefix in PER_NODE.values():
        ref = db.get_message_by_name(prefix + "1")
        for n in range(2, 5):
            m = db.get_message_by_name(prefix + str(n))
            assert m.frame_id == ref.frame_id - 1 + n
            assert m.length == ref.length
            assert [(s.name, s.start, s.length, s.is_signed, s.scale, s.is_float) for s in m.signals] == \
                [(s.name, s.start, s.length, s.is_signed, s.scale, s.is_float) for s in ref.signals]


def test_issue_ranges_and_resolutions() -> None:
    p = protocol()
    cmd = p.kinds["command"]
    assert cmd.scales[0] <= 0.01 and cmd.mins[0] <= -60 and cmd.maxs[0] >= 60
    ref = p.kinds["reference"]
    assert ref.scales[0] <= 1e-3 and ref.mins[0] <= -400 and ref.maxs[0] >= 400
    # int32 raw range must hold the DBC range
    assert 400 / ref.scales[0] < 2**31 and 200 / cmd.scales[0] < 2**31


def test_bad_values_and_lengths_raise_protocol_error() -> None:
    p = protocol()
    with pytest.raises(ProtocolError):
        p.kinds["command"].pack(1e6, 1, 0)
    with pytest.raises(ProtocolError):
        p.kinds["command"].pack(float("nan"), 1, 0)
    with pytest.raises(ProtocolError):
        p.kinds["feedback"].unpack(b"\x00" * 3)
    with pytest.raises(ProtocolError):
        p.frame_id("feedback", 0)
    assert p.classify(0x77F) == ("heartbeat", 127)  # 0x700 + 127: the last heartbeat ID
    assert p.classify(0x7FF) is None  # 0x700 + 255: no such node
    assert p.classify(0x600) is None  # SDO is not in our DBC


def test_sync_counter_wraps_1_to_240() -> None:
    assert next_sync_counter(1) == 2
    assert next_sync_counter(239) == 240
    assert next_sync_counter(240) == 1


def test_checked_in_c_codec_regenerates_identically() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        gen_c.generate(Path(tmp))
        for name in ("actuator.h", "actuator.c"):
            fresh = (Path(tmp) / name).read_bytes()
            checked_in = (REPO / "controller_c" / "generated" / name).read_bytes()
            assert fresh == checked_in, f"generated/{name} is stale: run python -m protocol.gen_c"


def test_c_and_python_bit_constants_agree_and_match_the_dbc() -> None:
    """Status bits and NMT values live in both languages: one test keeps them the same."""
    import re

    import protocol as P

    text = (REPO / "controller_c" / "src" / "proto_bits.h").read_text()
    c_vals = {m[1]: int(m[2], 16) for m in re.finditer(r"#define (\w+) (0x[0-9A-Fa-f]+)u", text)}
    c_vals.update({m[1]: int(m[2]) for m in re.finditer(r"#define (\w+) (\d+)u?\b", text)})
    assert len(c_vals) >= 20
    for name, value in c_vals.items():
        assert getattr(P, name) == value, name
    choices = protocol().db.get_message_by_name("Heartbeat_Node1").get_signal_by_name("HB_State").choices
    assert choices is not None
    by_name = {str(v): k for k, v in choices.items()}
    assert (by_name["BootUp"], by_name["Stopped"], by_name["Operational"], by_name["PreOperational"]) == (
        P.HB_BOOTUP, P.HB_STOPPED, P.HB_OPERATIONAL, P.HB_PREOP)
    assert protocol().db.get_message_by_name("SYNC").get_signal_by_name("SYNC_Counter").maximum == \
        P.SYNC_COUNTER_MAX
    # The ranges the config parsers take from here (rig/inputs/ctrlconfig.py, controller_c/src/config.c).
    db = protocol().db
    for n in range(1, P.N_CHANNELS + 1):
        volts = db.get_message_by_name(f"Command_Node{n}").get_signal_by_name("CMD_Voltage")
        assert (volts.minimum, volts.maximum) == (-P.CMD_VOLTAGE_MAX_V, P.CMD_VOLTAGE_MAX_V)
    for kind in ("Command_Node", "Feedback_Node", "Heartbeat_Node", "EMCY_Node", "Reference_Ch"):
        assert sum(m.name.startswith(kind) for m in db.messages) == P.N_CHANNELS, kind
    assert P.NODE_ID_MAX == 127  # CiA 301; a node's COB-IDs base + node_id stay in their ranges
    assert all(m.frame_id - 1 + P.NODE_ID_MAX < 0x800 for m in db.messages if m.name.endswith("1"))


def test_checked_in_codec_table_regenerates_identically() -> None:
    from protocol import gen_codecs

    assert CODECS_PATH.read_text() == gen_codecs.table(), "protocol/codecs.json is stale: " \
        "run python -m protocol.gen_codecs"


def test_codec_table_equals_the_codecs_cantools_derives() -> None:
    from protocol import Protocol, codec_table

    fast, ref = Protocol(), Protocol(use_table=False)
    assert fast.from_table and not ref.from_table
    for a, b in zip((fast.nmt, fast.sync, *fast.kinds.values()), (ref.nmt, ref.sync, *ref.kinds.values()),
                    strict=True):
        assert codec_table(a) == codec_table(b)
        assert a.fmt.format == b.fmt.format and a.fmt.size == b.fmt.size
    assert fast.bases == ref.bases and fast.kinds.keys() == ref.kinds.keys()


def test_a_stale_codec_table_is_not_used(tmp_path: Path) -> None:
    import protocol as proto

    dbc = tmp_path / "actuator.dbc"
    dbc.write_text(proto.DBC_PATH.read_text() + "\n")  # same messages, another SHA-256
    old = proto.DBC_PATH
    try:
        proto.DBC_PATH = dbc  # the table was made from another file's bytes
        assert proto._load_codecs(dbc) is None
        assert not proto.Protocol(dbc).from_table
    finally:
        proto.DBC_PATH = old


def test_a_frame_only_process_does_not_import_cantools() -> None:
    import sys

    code = ("import sys, plant_py.node, rig.bus.execute, rig.bus.plantserver; from protocol import protocol; "
            "protocol().frame_id('feedback', 1); print('cantools' in sys.modules, 'numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.split() == ["False", "False"], out
