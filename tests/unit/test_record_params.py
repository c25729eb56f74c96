"""rig/record/params.py: the parameter timeline decoded from recorded SDO traffic (expedited and
segmented downloads, aborts, staged writes and their commit, the registry's hook, the cycle), the
controller's and the drives' (0x2300, their cycle rule and the apply-at time)."""

from __future__ import annotations

import math
import random
import struct

import pytest

from plant_py.model import ChannelParams
from protocol import ctrlparams, od
from rig.record import params

pytestmark = pytest.mark.unit

NODE = ctrlparams.SDO_NODE_ID_DEFAULT
SYNC = (0x080, b"\x01")


def _expedited(node: int, index: int, sub: int, raw: bytes, ok: bool = True) -> list[tuple[int, bytes]]:
    n = 4 - len(raw)
    req = bytes([0x23 | n << 2, index & 0xFF, index >> 8, sub]) + raw + bytes(n)
    ans = bytes([0x60, index & 0xFF, index >> 8, sub, 0, 0, 0, 0]) if ok else \
        bytes([0x80, index & 0xFF, index >> 8, sub]) + struct.pack("<I", 0x06090031)
    return [(0x600 + node, req), (0x580 + node, ans)]


def _segmented(node: int, index: int, sub: int, raw: bytes,
               fail_last: bool = False) -> list[tuple[int, bytes]]:
    out = [(0x600 + node, bytes([0x21, index & 0xFF, index >> 8, sub]) + struct.pack("<I", len(raw))),
           (0x580 + node, bytes([0x60, index & 0xFF, index >> 8, sub, 0, 0, 0, 0]))]
    toggle, pos = 0, 0
    while pos < len(raw):
        chunk = raw[pos:pos + 7]
        pos += len(chunk)
        last = pos >= len(raw)
        out.append((0x600 + node, bytes([toggle << 4 | (7 - len(chunk)) << 1 | int(last)]) + chunk
                    + bytes(7 - len(chunk))))
        if last and fail_last:
            out.append((0x580 + node, bytes([0x80, index & 0xFF, index >> 8, sub, 0x31, 0, 9, 6])))
        else:
            out.append((0x580 + node, bytes([0x20 | toggle << 4]) + bytes(7)))
        toggle ^= 1
    return out


def _frames(*parts: list[tuple[int, bytes]]) -> list[params.Frame]:
    out: list[params.Frame] = []
    for part in parts:
        for cid, data in part:
            out.append((len(out) * 1_000_000, cid, data, False))
    return out


def _kp(ch: int) -> tuple[int, int]:
    o = ctrlparams.lookup(f"ch{ch}.kp")
    return o.index, o.sub


def _commit(ch: int, value: int = 1) -> list[tuple[int, bytes]]:
    return _expedited(NODE, ctrlparams.channel_index(ch), ctrlparams.CHANNEL_COMMIT_SUB, bytes([value]))


def test_segmented_real64_write_and_commit_make_one_entry_at_the_next_sync() -> None:
    reg = params.default_registry()
    frames = _frames([SYNC, SYNC], _segmented(NODE, *_kp(2), struct.pack("<d", 3.0)), _commit(2), [SYNC])
    tl = params.timeline(frames, reg, {"ch2.kp": 2.5})
    assert tl.entries == [{"t_s": tl.entries[0]["t_s"], "cycle": 3, "node": NODE, "key": "ch2.kp",
                           "old": 2.5, "new": 3.0, "source": "sdo"}]
    assert params.log_line(tl.entries[0]) == "ch2 kp 2.5 → 3.0 at cycle 3"
    assert tl.entries[0]["t_s"] > 0


def test_staged_without_commit_or_with_commit_zero_makes_no_entry() -> None:
    reg = params.default_registry()
    kp = _segmented(NODE, *_kp(1), struct.pack("<d", 4.0))
    assert params.timeline(_frames([SYNC], kp, [SYNC]), reg).entries == []
    assert params.timeline(_frames([SYNC], kp, _commit(1, 0), _commit(1), [SYNC]), reg).entries == []


def test_refused_and_aborted_writes_are_not_listed() -> None:
    reg = params.default_registry()
    o = ctrlparams.lookup("fb_missing_max_cycles")
    refused = _expedited(NODE, o.index, o.sub, struct.pack("<I", 5), ok=False)
    failed = _segmented(NODE, *_kp(3), struct.pack("<d", 9.0), fail_last=True)
    commit = _expedited(NODE, ctrlparams.CONTROLLER_INDEX, ctrlparams.CONTROLLER_COMMIT_SUB, b"\x01")
    tl = params.timeline(_frames([SYNC], refused, failed, commit, _commit(3), [SYNC]), reg)
    assert tl.entries == []
    ok = _expedited(NODE, o.index, o.sub, struct.pack("<I", 5))
    tl = params.timeline(_frames([SYNC], ok, commit, [SYNC, SYNC]), reg, {"fb_missing_max_cycles": 3})
    got = [(e["key"], e["old"], e["new"], e["cycle"]) for e in tl.entries]
    assert got == [("fb_missing_max_cycles", 3, 5, 2)]
    assert params.log_line(tl.entries[0]) == "controller fb_missing_max_cycles 3 → 5 at cycle 2"


def test_a_hook_names_another_nodes_objects_applied_without_commit() -> None:
    def drives(reg: params.Registry, nodes: object) -> None:
        reg.add(2, 0x2300, 1, params.Param("drive2.J", 0x8))

    params.REGISTRY_HOOKS.append(drives)
    try:
        reg = params.default_registry()
    finally:
        params.REGISTRY_HOOKS.remove(drives)
    frames = _frames([SYNC], _expedited(2, 0x2300, 1, struct.pack("<f", 5e-3)),
                     _expedited(2, 0x2300, 2, b"\x01\x00\x00\x00"), [SYNC])
    tl = params.timeline(frames, reg)
    assert [(e["key"], e["cycle"], e["old"]) for e in tl.entries] == [("drive2.J", 2, None)]
    assert tl.entries[0]["new"] == pytest.approx(5e-3)
    assert tl.unknown == 1  # 0x2300 sub 2 is named by nobody
    assert params.log_line(tl.entries[0]).startswith("drive2 J ")


def test_every_object_has_a_unique_address_and_name() -> None:
    objs = ctrlparams.objects()
    assert len({(o.index, o.sub) for o in objs}) == len(objs)
    assert len({o.name for o in objs}) == len(objs)
    assert ctrlparams.lookup("ch4.v_limit_volt").index == 0x2104


def test_a_segment_answer_with_the_wrong_toggle_confirms_nothing() -> None:
    reg = params.default_registry()
    seg = _segmented(NODE, *_kp(2), struct.pack("<d", 3.0))
    cid, ans = seg[-1]
    seg[-1] = (cid, bytes([ans[0] ^ 0x10]) + ans[1:])  # the second segment answered with toggle 0
    assert params.timeline(_frames([SYNC], seg, _commit(2), [SYNC]), reg).entries == []


def test_the_mcap_log_reads_the_change_with_the_configs_old_value() -> None:
    from rig.record.mcapfile import log_entries

    frames = _frames([SYNC, SYNC], _segmented(NODE, *_kp(2), struct.pack("<d", 3.0)), _commit(2), [SYNC])
    meta = {"controller_config": {"path": "c.ini", "text": "[channel.2]\nkp = 2.75\n"}}
    logs = [text for _t, _lvl, src, text in log_entries(frames, meta) if src == "tune"]
    assert logs == ["ch2 kp 2.75 → 3.0 at cycle 3"]
    meta = {"controller_config": {"path": "c.ini", "text": "[controller]\nsdo_node_id = 9\n"}}
    assert [s for _t, _l, s, _x in log_entries(frames, meta) if s == "tune"] == []  # another node's


# ---- the drives' plant record 0x2300 (the REQUEST rule) and the decoder's edges ---------------------

DT_S = 0.02
PLANT = od.PLANT_PARAMS


def _channels() -> list[ChannelParams]:
    return [ChannelParams(), ChannelParams(J_kgm2=5e-3), ChannelParams(load_Nm=0.1), ChannelParams()]


def _loads(frames: list[params.Frame]) -> list[tuple[str, object, object, int, float]]:
    return [(e["key"], e["old"], e["new"], e["cycle"], e["t_s"])
            for e in params.load_timeline(frames, (1, 2, 3, 4), DT_S, _channels())]


def test_a_drives_write_acts_at_the_sync_after_its_last_request_frame() -> None:
    seg = _segmented(2, PLANT, 1, struct.pack("<d", 6e-3))
    late = seg[:-1] + [SYNC] + seg[-1:]  # the drive's last answer recorded after the next SYNC
    fric = _expedited(3, PLANT, 7, struct.pack("<H", 800))
    frames = _frames([SYNC, SYNC], late, [SYNC], fric, [SYNC])
    assert _loads(frames) == [("drive2.J", 5e-3, 6e-3, 3, 0.04), ("drive3.friction", 1000, 800, 5, 0.08)]
    tl = params.load_timeline(frames, (1, 2, 3, 4), DT_S, _channels())
    assert tl[0] == {"t_s": 0.04, "cycle": 3, "node": 2, "key": "drive2.J", "old": 5e-3, "new": 6e-3,
                     "source": "sdo"}
    assert params.log_line(tl[1]) == "drive3 friction 1000 → 800 at cycle 5"
    assert params.entry_channels(tl[1]) == (3,)


def test_the_apply_at_time_names_the_sync_of_later_writes_of_that_node() -> None:
    at = _segmented(1, PLANT, od.PLANT_APPLY_AT, struct.pack("<d", 2.0))
    load = _segmented(1, PLANT, 6, struct.pack("<d", 0.25))
    other = _segmented(2, PLANT, 6, struct.pack("<d", 0.5))  # another node: at the next SYNC
    again = _segmented(1, PLANT, 6, struct.pack("<d", 0.3))
    at0 = _segmented(1, PLANT, od.PLANT_APPLY_AT, struct.pack("<d", 0.0))
    past = _segmented(1, PLANT, od.PLANT_APPLY_AT, struct.pack("<d", 0.01))  # before the next SYNC
    frames = _frames([SYNC], at, load, other, [SYNC], again, at0, load, past, again, [SYNC])
    assert _loads(frames) == [("drive2.load", 0.0, 0.5, 2, 0.02), ("drive1.load", 0.3, 0.25, 3, 0.04),
                              ("drive1.load", 0.25, 0.3, 3, 0.04), ("drive1.load", 0.0, 0.25, 101, 2.0),
                              ("drive1.load", 0.25, 0.3, 101, 2.0)]
    # 1.999999 s is SYNC 101 as well (k dt within 1e-6 cycles), 2.01 s the one after
    for at_s, cycle in ((2.0 - 1e-9, 101), (2.01, 102)):
        frames = _frames([SYNC], _segmented(1, PLANT, 8, struct.pack("<d", at_s)), load, [SYNC])
        assert [c for _k, _o, _n, c, _t in _loads(frames)] == [cycle]


def test_a_refused_or_unnamed_drive_write_is_no_entry() -> None:
    refused = _expedited(4, PLANT, 7, struct.pack("<H", 20000), ok=False)
    failed = _segmented(4, PLANT, 2, struct.pack("<d", -1.0), fail_last=True)
    other = _expedited(4, 0x1017, 0, struct.pack("<H", 100))  # the heartbeat time: not a plant change
    sub9 = _expedited(4, PLANT, 9, struct.pack("<H", 1))
    short = _expedited(4, PLANT, 7, b"\x05")  # one byte for an UNSIGNED16
    wide = _expedited(4, PLANT, 7, b"\x05\x00\x00\x00")  # four, the size given: not cut to two
    ok = _expedited(4, PLANT, 7, struct.pack("<H", 500))
    node5 = _expedited(5, PLANT, 1, bytes(4))  # no drive of the run
    frames = _frames([SYNC], refused, failed, other, sub9, short, wide, ok, node5, [SYNC])
    assert _loads(frames) == [("drive4.friction", 1000, 500, 2, 0.02)]
    reg = params.Registry()
    params.add_drives(reg, (1, 2, 3, 4))
    tl = params.timeline(frames, reg, {}, DT_S)
    assert (len(tl.entries), tl.unknown) == (1, 4)  # 0x1017, sub 9, the one- and four-byte values
    assert tl.entries[0]["old"] is None  # no values before the run given


def test_the_drives_names_and_values_before_the_run_follow_the_channels() -> None:
    vals = params.drive_values((7, 3), _channels())
    assert vals["drive1.J"] == 4e-3 and vals["drive2.J"] == 5e-3 and vals["drive1.friction"] == 1000
    assert set(vals) == {f"drive{c}.{k}" for c in (1, 2) for k in params.DRIVE_KEYS.values()}
    assert all(isinstance(v, float) for k, v in vals.items() if not k.endswith("friction"))
    assert isinstance(vals["drive2.friction"], int)
    frames = _frames([SYNC], _segmented(3, PLANT, 6, struct.pack("<d", 0.2)), [SYNC])
    tl = params.load_timeline(frames, (7, 3), DT_S, _channels()[:1])  # channel 2's values unknown
    assert [(e["key"], e["node"], e["old"]) for e in tl] == [("drive2.load", 3, None)]
    assert params.load_timeline(frames, (3, 3), DT_S, _channels())[0]["key"] == "drive1.load"


def test_in_the_summary_the_controllers_changes_of_a_cycle_come_before_the_drives() -> None:
    from rig.inputs import ctrlconfig

    cfg = ctrlconfig.loads("", "<defaults>")
    drive = _segmented(2, PLANT, 1, struct.pack("<d", 6e-3))
    at = _segmented(3, PLANT, 8, struct.pack("<d", 0.02))  # drive 3's next write acts at SYNC 2
    tune = _segmented(NODE, *_kp(2), struct.pack("<d", 3.0)) + _commit(2)
    frames = _frames([SYNC], drive, at, _segmented(3, PLANT, 1, struct.pack("<d", 7e-3)), tune, [SYNC],
                     _segmented(1, PLANT, 1, struct.pack("<d", 8e-3)), [SYNC])
    got = [(e["key"], e["cycle"], e["old"]) for e in params.summary_timeline(frames, cfg, _channels())]
    kp = ctrlconfig.flat_values(cfg)["ch2.kp"]
    assert got == [("ch2.kp", 2, kp), ("drive2.J", 2, 5e-3), ("drive3.J", 2, 4e-3), ("drive1.J", 3, 4e-3)]
    assert params.summary_timeline(frames, cfg)[1]["old"] is None  # no plant given
    assert [e["key"] for e in params.run_timeline(frames, cfg).entries] == ["ch2.kp"]


def test_a_rule_by_sync_number_needs_the_sync_period() -> None:
    reg = params.Registry()
    params.add_drives(reg, (1,))
    frames = _frames([SYNC], _segmented(1, PLANT, 1, struct.pack("<d", 6e-3)), [SYNC])
    with pytest.raises(ValueError, match="drive1.J acts by SYNC number and needs dt_s"):
        params.timeline(frames, reg)


def _decoded(frames: list[params.Frame], node: int = 2) -> params.Downloads:
    return params.downloads(frames, {node})


def test_the_decoder_follows_the_servers_on_the_edges() -> None:
    j = struct.pack("<d", 6e-3)
    seg = _segmented(2, PLANT, 1, j)
    # a middle segment's answer missing from the recording: the last answer confirms it
    got = _decoded(_frames([SYNC], seg[:3] + seg[4:]))
    assert [(a.node, a.index, a.sub, a.raw, a.syncs_answer, a.syncs_request) for a in got.accepted] == [
        (2, PLANT, 1, j, 1, 1)]
    # the last answer with the bit of the segment before, the initiate's answer repeated: no confirmation
    assert _decoded(_frames(seg[:-1] + [(0x582, bytes([0x20]) + bytes(7))])).accepted == []
    assert _decoded(_frames(seg[:-1] + [seg[1]])).accepted == []
    # an expedited write is confirmed by its initiate's answer for its object only
    exp = _expedited(2, PLANT, 7, struct.pack("<H", 9))
    assert _decoded(_frames(exp[:1] + [(0x582, bytes([0x20]) + bytes(7))])).accepted == []
    assert _decoded(_frames(exp[:1] + [(0x582, bytes([0x60, 0x00, 0x23, 8]) + bytes(4))])).accepted == []
    assert _decoded(_frames(exp[:1] + [(0x582, b"")] + exp[1:])).accepted[0].raw == struct.pack("<H", 9)
    # a request that ends the download on the server ends it here: an upload, the client's abort
    # (of any length), a segment after the last, a segment for an expedited write
    for cut in ((0x602, bytes([0x40, 0, 0x23, 1]) + bytes(4)), (0x602, b"\x80"), seg[-2]):
        assert _decoded(_frames(seg[:-1] + [cut] + seg[-1:])).accepted == [], cut  # before the last answer
    assert _decoded(_frames(exp[:1] + [(0x602, bytes(8))] + exp[1:])).accepted == []
    # a short or empty request frame is no SDO frame (the server answers it with an abort)
    assert len(_decoded(_frames(seg[:4] + [(0x602, b""), (0x602, seg[4][1][:5])] + seg[4:])).accepted) == 1
    # block download: counted, and it ends the transfer; a segment out of order: counted
    assert _decoded(_frames(seg[:2] + [(0x602, bytes([0xC6]) + bytes(7))] + seg[2:])).undecoded == 1
    bad = seg[:2] + [(0x602, bytes([0x10]) + seg[2][1][1:])] + seg[3:]
    assert (_decoded(_frames(bad)).undecoded, _decoded(_frames(bad)).accepted) == (1, [])
    assert _decoded(_frames(exp[:1] + [(0x602, bytes(8))])).undecoded == 1
    # other nodes and ids are not read; the first SYNC's time
    frames = _frames([SYNC], seg, [(0x780 + 2, b"\x05")], [SYNC])
    assert (_decoded(frames, 3).accepted, _decoded(frames).t0_ns, _decoded(_frames(seg)).t0_ns) == ([], 0, 0)
    assert _decoded(_frames([(0x701, b"")], [SYNC], seg)).t0_ns == 1_000_000


def _unsized(node: int, index: int, sub: int, data4: bytes, n: int = 0) -> list[tuple[int, bytes]]:
    hdr = bytes([index & 0xFF, index >> 8, sub])
    return [(0x600 + node, bytes([0x22 | n << 2]) + hdr + data4), (0x580 + node, b"\x60" + hdr + bytes(4))]


def test_an_expedited_write_without_its_size_is_read_as_the_object_takes_it() -> None:
    """s = 0: 4 data bytes, of which an object of up to 4 bytes takes its own size (the servers:
    plant_py/canopen/sdo.py, controller_c/src/sdo_server.c); an 8-byte object cannot be sent so."""
    o = ctrlparams.lookup("fb_missing_max_cycles")
    unsized = _unsized(NODE, o.index, o.sub, bytes([5, 0, 0, 0]))
    index, sub = ctrlparams.CONTROLLER_INDEX, ctrlparams.CONTROLLER_COMMIT_SUB
    commit = _unsized(NODE, index, sub, bytes([1, 0, 0xAA, 0]))
    tl = params.timeline(_frames([SYNC], unsized, commit, [SYNC]), params.default_registry())
    assert [(e["key"], e["new"]) for e in tl.entries] == [("fb_missing_max_cycles", 5)]
    fric = _unsized(2, PLANT, 7, bytes([0x20, 0x03, 0xAA, 0xBB]), n=3)  # n is read only with s set
    real = _unsized(2, PLANT, 1, bytes([1, 2, 3, 4]))
    assert _loads(_frames([SYNC], fric, real, [SYNC])) == [("drive2.friction", 1000, 800, 2, 0.02)]


def _client(rnd: random.Random, index: int, sub: int, raw: bytes) -> list[bytes]:
    """One download's requests, now and then wrong as a client may send them (no size, a wrong
    toggle or length, an extra byte, an upload or abort in between, a short frame)."""
    hdr = bytes([index & 0xFF, index >> 8, sub])
    if len(raw) <= 4 and rnd.random() < 0.6:
        n = 4 - len(raw)
        return [bytes([0x23 | n << 2 if rnd.random() < 0.8 else 0x22]) + hdr + raw + bytes(n)]
    raw += b"\x01" * (rnd.random() < 0.05)
    sized = rnd.random() < 0.8
    out = [b"\x21" + hdr + struct.pack("<I", len(raw)) if sized else b"\x20" + hdr + bytes(4)]
    for k in range(0, len(raw), 7):
        chunk = raw[k:k + 7]
        t = (len(out) - 1) % 2 ^ (rnd.random() < 0.05)
        cmd = t << 4 | (7 - len(chunk)) << 1 | int(k + 7 >= len(raw))
        out.append(bytes([cmd]) + chunk + bytes(7 - len(chunk)))
    if rnd.random() < 0.1:
        odd = rnd.choice([b"\x40" + hdr + bytes(4), b"\x80" + hdr + bytes(4), out[0][:rnd.randrange(0, 8)]])
        out.insert(rnd.randrange(1, len(out) + 1), odd)
    return out


def test_the_drives_entries_are_the_writes_their_sdo_servers_took() -> None:
    """Random downloads through the drives' own SDO servers (plant_py/canopen/sdo.py), a client
    waiting for each answer, SYNCs between: the timeline lists exactly the writes the servers took
    (value and order), each at the SYNC after its last request or at its apply-at time."""
    from plant_py.canopen.objdict import NodeDict
    from plant_py.canopen.sdo import SdoServer

    rnd = random.Random(20261224)
    n_entries = 0
    for _run in range(150):
        dicts = {n: NodeDict(n) for n in (1, 2, 3, 4)}
        servers = {n: SdoServer(d) for n, d in dicts.items()}
        wrote: list[tuple[int, int]] = []
        for d in dicts.values():
            d.on_write.append(lambda i, s, w=wrote: w.append((i, s)))
        took: list[tuple[int, int, object, int]] = []  # node, sub, value, the cycle it acts in
        syncs, at_s = 0, {n: 0.0 for n in dicts}
        frames: list[tuple[int, bytes]] = []
        for _k in range(rnd.randrange(1, 30)):
            node, sub = rnd.choice([1, 2, 3, 4]), rnd.choice([1, 2, 3, 4, 5, 6, 7, 8, 8, 9])
            if sub == 7:
                raw = struct.pack("<H", rnd.randrange(0, 3000))
            else:
                raw = struct.pack("<d", rnd.choice([rnd.uniform(-1, 2), rnd.randrange(0, 60) * DT_S]))
            wrote.clear()
            for req in _client(rnd, PLANT, sub, raw):
                frames.append((0x600 + node, req))
                ans = servers[node].handle(req)
                if ans is None:
                    break
                frames.append((0x580 + node, ans))
                if ans[0] == 0x80:
                    break
            if wrote and sub == od.PLANT_APPLY_AT:
                at_s[node] = float(dicts[node][(PLANT, sub)])
            elif wrote:
                row = max(syncs, math.ceil(at_s[node] / DT_S - 1e-6)) if at_s[node] > 0 else syncs
                took.append((node, sub, dicts[node][(PLANT, sub)], row + 1))
            k = rnd.choice([0, 0, 1, 2])
            frames += [SYNC] * k
            syncs += k
        inv = {k: s for s, k in params.DRIVE_KEYS.items()}
        tl = params.load_timeline(_frames(frames), (1, 2, 3, 4), DT_S)
        got = [(e["node"], inv[e["key"].split(".")[1]], e["new"], e["cycle"]) for e in tl]
        assert got == sorted(took, key=lambda g: g[3])
        n_entries += len(got)
    assert n_entries > 500


def test_the_registry_holds_each_object_by_its_name_group_and_rule() -> None:
    reg = params.Registry()
    params.add_controller(reg, NODE)
    assert {p.name for p in reg.params.values()} == {o.name for o in ctrlparams.objects(4)}
    assert {p.group for p in reg.params.values()} == {"controller", "ch1", "ch2", "ch3", "ch4"}
    commit = (NODE, ctrlparams.channel_index(2), ctrlparams.CHANNEL_COMMIT_SUB)
    assert reg.params[commit] == params.Param("ch2.commit", ctrlparams.UNSIGNED8, "ch2", commit=True)
    two = params.default_registry(NODE, (1, 2)).params
    assert {p.name for p in two.values()} == {o.name for o in ctrlparams.objects(2)}
    drv = params.Registry()
    params.add_drives(drv, (5,))
    assert len(drv.params) == 8 and drv.nodes() == {5}
    assert drv.params[(5, PLANT, 1)] == params.Param("drive1.J", od.REAL64, "drive1", acts=params.REQUEST)
    assert drv.params[(5, PLANT, 7)] == params.Param("drive1.friction", od.UNSIGNED16, "drive1",
                                                     acts=params.REQUEST)
    assert drv.params[(5, PLANT, 8)] == params.Param("drive1.apply_at_s", od.REAL64, "drive1",
                                                     acts=params.REQUEST, apply_at=True)


def test_the_hooks_get_the_drives_nodes_of_the_run() -> None:
    from rig.inputs import ctrlconfig

    seen: list[tuple[int, ...]] = []

    def hook(reg: params.Registry, nodes: object) -> None:
        seen.append(tuple(nodes))  # type: ignore[call-overload]

    cfg = ctrlconfig.loads("[channel.1]\nnode_id = 11\n", "c.ini")
    params.REGISTRY_HOOKS.append(hook)
    try:
        params.default_registry(NODE, (7, 8))
        params.run_timeline([], cfg)
        params.summary_timeline([], cfg)
    finally:
        params.REGISTRY_HOOKS.remove(hook)
    assert seen == [(7, 8), (11, 2, 3, 4), (11, 2, 3, 4)]


def test_a_controller_change_is_timed_by_its_confirmation_from_the_first_sync() -> None:
    o = ctrlparams.lookup("fb_missing_max_cycles")
    ok = _expedited(NODE, o.index, o.sub, struct.pack("<I", 5))
    commit = _expedited(NODE, ctrlparams.CONTROLLER_INDEX, ctrlparams.CONTROLLER_COMMIT_SUB, b"\x01")
    frames = _frames([(0x701, b"\x05")], [SYNC], ok, commit, [SYNC])  # SYNC at 1 ms, the commit's answer at 5
    assert [(e["t_s"], e["cycle"]) for e in params.timeline(frames, params.default_registry()).entries] == [
        (0.004, 2)]
    # no SYNC recorded: from the recording's clock; a drive's t_s is its SYNC's plant time, to the ns
    assert params.timeline(frames[2:-1], params.default_registry()).entries[0]["t_s"] == 0.005
    dt_s = 0.0123456789
    late = params.load_timeline(_frames([SYNC], _expedited(1, PLANT, 7, struct.pack("<H", 9))), (1,), dt_s)
    assert [(e["t_s"], e["cycle"]) for e in late] == [(0.012345679, 2)]


def test_the_decoder_counts_what_it_cannot_decode_and_ends_the_transfer() -> None:
    seg = _segmented(2, PLANT, 1, struct.pack("<d", 6e-3))
    block = (0x602, bytes([0xC6]) + bytes(7))
    frames = _frames(seg[:2] + [block] + seg[2:] + [block])
    got = _decoded(frames)
    assert (got.undecoded, got.accepted) == (2, [])
    reg = params.Registry()
    params.add_drives(reg, (2,))
    assert params.timeline(frames, reg, {}, DT_S).undecoded == 2
    twice = seg[:2] + [(0x602, bytes([0x10]) + bytes(7))] + seg[:2] + [(0x602, bytes([0x10]) + bytes(7))]
    assert _decoded(_frames(twice)).undecoded == 2
    assert _decoded(_frames([block, (0x603, block[1])]), 3).undecoded == 1  # nothing pending; node 2 not read


def test_an_answer_confirms_only_while_its_transfer_is_open_and_only_as_an_sdo_frame() -> None:
    exp = _expedited(2, PLANT, 7, struct.pack("<H", 9))
    abort = (0x582, bytes([0x80, 0x00, 0x23, 7, 0x31, 0, 9, 6]))
    assert _decoded(_frames(exp[:1] + [abort] + exp[1:])).accepted == []  # the answer again after the abort
    short_ok, short_abort = (0x582, exp[1][1][:4]), (0x582, abort[1][:4])
    assert _decoded(_frames(exp[:1] + [short_ok])).accepted == []
    assert len(_decoded(_frames(exp[:1] + [short_ok, short_abort] + exp[1:])).accepted) == 1


def test_an_object_of_a_type_without_a_format_is_counted_not_read() -> None:
    reg = params.Registry()
    reg.add(2, 0x2400, 0, params.Param("drive2.name", od.VISIBLE_STRING))
    tl = params.timeline(_frames(_unsized(2, 0x2400, 0, b"ab\x00\x00"), _expedited(2, 0x2400, 0, b"ab")), reg)
    assert (tl.entries, tl.unknown) == ([], 2)


def test_entries_name_their_channels_and_read_as_log_lines() -> None:
    ch = params.entry_channels
    assert [ch({"key": k}) for k in ("ch2.kp", "drive3.J", "ch2.kp.x", "dt_s", "xy2.k", "chx.kp")] == [
        (2,), (3,), (2,), (1, 2, 3, 4), (1, 2, 3, 4), (1, 2, 3, 4)]
    assert ch({"key": "dt_s"}, 2) == (1, 2)
    e = {"key": "drive2.J", "old": None, "new": 5e-3, "cycle": 2}
    assert params.log_line(e) == "drive2 J ? → 0.005 at cycle 2"
    assert params.log_line({**e, "key": "ch2.kp.x", "old": 3}) == "ch2 kp.x 3 → 0.005 at cycle 2"
    line = "controller dt_s 0.30000000000000004 → 0.005 at cycle 2"
    assert params.log_line({**e, "key": "dt_s", "old": 0.1 + 0.2}) == line
