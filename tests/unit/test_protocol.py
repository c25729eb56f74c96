"""The DBC is the single source: cantools, the fast codec and the generated C agree on golden bytes."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import pytest

from protocol import (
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


def test_vectors_file_is_current() -> None:
    assert (REPO / "protocol" / "test_vectors.txt").read_text() == make_vectors.render()


@pytest.mark.parametrize("name,fid,data,values", VECTORS, ids=[f"{v[0]}-{i}" for i, v in enumerate(VECTORS)])
def test_cantools_matches_golden_bytes(name: str, fid: int, data: bytes, values: dict[str, float]) -> None:
    msg = protocol().db.get_message_by_name(name)
    assert msg.frame_id == fid
    assert msg.encode(values, scaling=True, strict=True) == data
    decoded = msg.decode(data, decode_choices=False)
    for k, v in values.items():
        assert math.isclose(float(decoded[k]), v, rel_tol=0, abs_tol=1e-9), k


@pytest.mark.parametrize("name,fid,data,values", VECTORS, ids=[f"{v[0]}-{i}" for i, v in enumerate(VECTORS)])
def test_fast_codec_matches_golden_bytes(name: str, fid: int, data: bytes, values: dict[str, float]) -> None:
    p = protocol()
    cls = p.classify(fid)
    assert cls is not None
    kind, node = cls
    codec = p.sync if kind == "sync" else p.nmt if kind == "nmt" else p.kinds[kind]
    if node:
        assert p.frame_id(kind, node) == fid
    assert codec.pack(*(values[s] for s in codec.signals)) == data
    for s, got in zip(codec.signals, codec.unpack(data), strict=True):
        assert math.isclose(got, values[s], rel_tol=0, abs_tol=1e-9), s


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
    assert p.classify(0x7FF) is None or p.classify(0x7FF)[0] in PER_NODE  # 0x7FF is heartbeat of node 127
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
