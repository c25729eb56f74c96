"""Property tests (hypothesis): arbitrary input to the codec, the scenario loader and the canlog
reader gives a valid object or a located error, never a traceback (docs/faults.md, "Fuzzing")."""

from __future__ import annotations

import math
import struct
import tempfile
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plant_py.errors import PlantError
from protocol import ProtocolError, protocol
from protocol.frames import CAN_MAX_DLEN
from rig.errors import ConfigError
from rig.inputs import scenario
from rig.record.canlog import LOG_REC, read_canlog
from rig.record.extract import extract_cycles

REPO = Path(__file__).resolve().parents[2]
CTRL = REPO / "controller_c" / "config" / "memo.ini"
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_CODECS = [protocol().nmt, protocol().sync, *protocol().kinds.values()]


@SETTINGS
@given(st.sampled_from(_CODECS), st.binary(max_size=12))
def test_codec_unpack_arbitrary_bytes(codec: Any, data: bytes) -> None:
    try:
        values = codec.unpack(data)
    except ProtocolError as exc:
        assert codec.name in str(exc) and len(data) != codec.length
        return
    assert len(data) == codec.length and len(values) == len(codec.signals)


@SETTINGS
@given(st.sampled_from(_CODECS), st.data())
def test_codec_round_trip_in_range(codec: Any, data: st.DataObject) -> None:
    vals = []
    for lo, hi, scale, isf in zip(codec.mins, codec.maxs, codec.scales, codec.is_float, strict=True):
        if isf:
            vals.append(data.draw(st.floats(lo, hi, width=32)))
        else:
            vals.append(data.draw(st.integers(math.ceil(lo / scale), math.floor(hi / scale))) * scale)
    out = codec.unpack(codec.pack(*vals))
    for v, o, scale in zip(vals, out, codec.scales, strict=True):
        assert abs(o - v) <= abs(scale) * 1e-6 + abs(v) * 1e-12


_KEYS = ["name", "description", "mode", "duration_s", "controller", "memo_case", "profile", "plant",
         "acceptance", "kind", "scale", "delay_s", "file", "column", "channels", "R_w_max", "corrupted",
         "faults", "channel", "t_s", "ch1", "ch2", "J_kgm2", "ks_Nm_rad", "bogus"]
_LEAF = (st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True)
         | st.sampled_from(["wr1", "wr2", "zero", "csv", "lockstep", "realtime", "off", "fail", "exclude",
                            str(CTRL), "", "\0"]) | st.text(max_size=8))
_DOC = st.recursive(_LEAF, lambda kids: st.lists(kids, max_size=3)
                    | st.dictionaries(st.sampled_from(_KEYS), kids, max_size=4), max_leaves=12)


@SETTINGS
@given(st.dictionaries(st.sampled_from(_KEYS), _DOC, max_size=6))
def test_scenario_loader_arbitrary_documents(doc: dict[str, Any]) -> None:
    doc = {k: v for k, v in doc.items() if v is not None}
    try:
        s = scenario.loads(doc, REPO / "scenarios" / "prop.toml")
    except ConfigError as exc:
        assert exc.exit_code == 2 and "prop.toml" in str(exc)
        return
    assert s.duration_s > 0 and len(s.profiles) == 4


@SETTINGS
@given(st.text(max_size=200))
def test_scenario_text_arbitrary(text: str) -> None:
    from plant_py.config import parse_scenario_text

    try:
        doc = parse_scenario_text(text, "t.toml")
    except PlantError as exc:
        assert "t.toml" in str(exc)
        return
    try:
        scenario.loads(doc, REPO / "scenarios" / "t.toml")
    except ConfigError as exc:
        assert "t.toml" in str(exc)


_REC = st.tuples(st.integers(-2**63, 2**63 - 1),
                 st.one_of(st.integers(0, 2**32 - 1),
                           st.sampled_from([0x080, 0x181, 0x182, 0x201, 0x281, 0x284, 0x681, 0x701])),
                 st.integers(0, 255), st.binary(min_size=8, max_size=8))


@SETTINGS
@given(st.lists(_REC, max_size=60), st.binary(max_size=23))
def test_canlog_reader_and_extract_arbitrary_records(recs: list[tuple[int, int, int, bytes]],
                                                     tail: bytes) -> None:
    raw = b"".join(LOG_REC.pack(t, struct.pack("<IB3x8s", cid, dlc, d)) for t, cid, dlc, d in recs)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.canlog"
        path.write_bytes(raw + tail)  # a partial last record, as a kill leaves it
        frames = read_canlog(path)
    assert len(frames) == len(recs)
    assert all(len(f[2]) <= CAN_MAX_DLEN for f in frames)
    data = extract_cycles(frames, [1, 2, 3, 4])
    assert data.counts.shape[0] == data.cycles
