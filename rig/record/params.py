"""The parameter timeline of a run: every accepted SDO write, decoded from the recorded bus.

One decoder reads every node's writes (CiA 301 expedited and segmented downloads: the client's
request on 0x600 + node, the server's answer on 0x580 + node). A write counts when the server
confirmed it: an initiate answered by 0x60 (expedited), the last segment answered by its segment
response (segmented). An abort (0x80) from either side drops the transfer; block transfers are not
decoded (counted in :attr:`Timeline.undecoded`). The rest as the servers take a download
(plant_py/canopen/sdo.py, controller_c/src/sdo_server.c): the segments' toggle bits alternate
from 0 (else: undecoded) and the last one's answer carries its bit; an upload or another command
ends a download; a frame of another length than 8 is no SDO frame (a server answers such a
request with an abort and sends none); an expedited write without its size gives the object as
many of its 4 bytes as its type has; the data are the segments' bytes (a server takes them only
when they make the announced size).

Which object a write reaches is named through a :class:`Registry`: (node, index, sub-index) ->
key name, data type and the rule of its cycle. :func:`add_controller` adds the controller's
dictionary (protocol/ctrlparams.py, names "ch2.kp", "fb_speed_limit_rad_s"), :func:`add_drives`
the drives' plant record 0x2300 (names "drive2.J"; docs/live.md "Live loads"), and
:func:`default_registry` calls every function in :data:`REGISTRY_HOOKS` too, where other
dictionaries register themselves. Writes to an object the registry does not know are counted in
:attr:`Timeline.unknown`, not listed.

A group with a commit entry (the controller's records) stages its writes: the entries appear when
the commit (value 1) is accepted, one per staged key, all at the commit's cycle; a commit of 0
discards them. A group without one applies each write as it is accepted.

The cycle of an entry is the first cycle the change acts in (SYNC 1 = cycle 1), by its object's rule:

- ``ANSWER`` (the controller): the first SYNC recorded after the server's confirmation (the
  controller processes SDO requests after its commands of a cycle and before the next SYNC);
  ``t_s`` is the confirmation's time from the first SYNC;
- ``REQUEST`` (a drive): the first SYNC after the download's last request frame (a drive handles
  its frames in bus order and applies a change at the next SYNC), or the first one at or after the
  apply-at time in force (0x2300 sub 8, an entry that sets the time and makes no entry itself);
  ``t_s`` is that SYNC's plant time. docs/live.md.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from protocol import ctrlparams, od
from rig.inputs.ctrlconfig import ControllerConfig, flat_values

SDO_RX_BASE, SDO_TX_BASE, SYNC_ID = 0x600, 0x580, 0x080
_FMT = {ctrlparams.UNSIGNED8: "<B", ctrlparams.UNSIGNED16: "<H", ctrlparams.UNSIGNED32: "<I",
        ctrlparams.REAL64: "<d", 0x8: "<f", 0x4: "<i", 0x3: "<h", 0x2: "<b"}
ANSWER, REQUEST = "answer", "request"  # the cycle rules (module doc); in a cycle, ANSWER's entries first
# the drives' 0x2300 sub-indices by rig load's keys
DRIVE_KEYS = {1: "J", 2: "ks", 3: "f", 4: "Ts", 5: "Tr", 6: "load", 7: "friction"}

Frame = tuple[int, int, bytes, bool]  # (t_ns, can_id, payload, tx), as rig.record.canlog


@dataclass(frozen=True)
class Param:
    """One writable object: its name, its CiA 301 data type, its role in a group, its cycle rule."""

    name: str
    dtype: int
    group: str = ""  # writes of one group with a commit entry are staged until the commit
    commit: bool = False  # this entry is the group's commit
    acts: str = ANSWER  # the rule of the cycle its change acts in (module doc)
    apply_at: bool = False  # this entry sets the group's apply-at time (s; REQUEST), no entry


@dataclass
class Registry:
    """(node, index, sub) -> Param for every dictionary the timeline should name."""

    params: dict[tuple[int, int, int], Param] = field(default_factory=dict)

    def add(self, node: int, index: int, sub: int, param: Param) -> None:
        self.params[(node, index, sub)] = param

    def nodes(self) -> set[int]:
        return {n for n, _i, _s in self.params}

    def groups_with_commit(self) -> set[tuple[int, str]]:
        return {(n, p.group) for (n, _i, _s), p in self.params.items() if p.commit}


def add_controller(reg: Registry, node: int, n_channels: int = 4) -> None:
    """The controller's dictionary (protocol/ctrlparams.py) on node."""
    for o in ctrlparams.objects(n_channels):
        group = f"ch{o.channel}" if o.channel else "controller"
        if o.key is None:
            reg.add(node, o.index, o.sub, Param(o.name, ctrlparams.UNSIGNED8, group, commit=True))
        else:
            reg.add(node, o.index, o.sub, Param(o.name, o.key.dtype, group))


def _drive(node_ids: Sequence[int], node: int) -> str:
    return f"drive{list(node_ids).index(node) + 1}"  # a node listed twice: its first channel


def add_drives(reg: Registry, node_ids: Sequence[int]) -> None:
    """The drives' plant record 0x2300 on each node (channel N = node_ids[N - 1]): "driveN.J" ...
    "driveN.friction" and the apply-at time, each applied at once by the REQUEST rule."""
    ents = {o.index: o for o in od.objects()}[od.PLANT_PARAMS].subs
    for node in node_ids:
        who = _drive(node_ids, node)
        for sub, key in DRIVE_KEYS.items():
            reg.add(node, od.PLANT_PARAMS, sub, Param(f"{who}.{key}", ents[sub].dtype, who, acts=REQUEST))
        reg.add(node, od.PLANT_PARAMS, od.PLANT_APPLY_AT,
                Param(f"{who}.apply_at_s", ents[od.PLANT_APPLY_AT].dtype, who, acts=REQUEST, apply_at=True))


def drive_values(node_ids: Sequence[int], channels: Sequence[Any]) -> dict[str, float | int]:
    """The drives' keys before the run, by name ("drive2.J"), from the channels' plant parameters
    (plant_py.model.ChannelParams; the friction scale starts at one)."""
    out: dict[str, float | int] = {}
    for node, p in zip(node_ids, channels, strict=False):
        who = _drive(node_ids, node)
        for sub, key in DRIVE_KEYS.items():
            name = od.PLANT_SUBS[sub]
            out[f"{who}.{key}"] = float(getattr(p, name)) if name else od.FRICTION_SCALE_ONE
    return out


# Functions that add other dictionaries: f(registry, drive_nodes); default_registry calls them.
REGISTRY_HOOKS: list[Callable[[Registry, Sequence[int]], None]] = []


def default_registry(controller_node: int = ctrlparams.SDO_NODE_ID_DEFAULT,
                     drive_nodes: Sequence[int] = (1, 2, 3, 4)) -> Registry:
    """The controller's dictionary and the hooks' (the drives' 0x2300 are :func:`add_drives`)."""
    reg = Registry()
    add_controller(reg, controller_node, len(drive_nodes))
    for hook in REGISTRY_HOOKS:
        hook(reg, drive_nodes)
    return reg


@dataclass
class Timeline:
    entries: list[dict[str, Any]] = field(default_factory=list)
    unknown: int = 0  # accepted writes to objects the registry does not name
    undecoded: int = 0  # block transfers, segments out of order, bad sizes


# -- the decoder: accepted downloads -------------------------------------------------------------

@dataclass(frozen=True)
class Accepted:
    """One download the server confirmed."""

    t_ns: int  # the confirmation's time
    syncs_answer: int  # SYNCs recorded before the confirmation
    syncs_request: int  # SYNCs recorded before the transfer's last request frame
    node: int
    index: int
    sub: int
    raw: bytes
    sized: bool = True  # False: an expedited write without its size (4 bytes: the object's type says)


@dataclass
class Downloads:
    accepted: list[Accepted] = field(default_factory=list)  # in bus order
    t0_ns: int = 0  # the first SYNC's time (0: none recorded)
    undecoded: int = 0


@dataclass
class _Transfer:
    index: int
    sub: int
    data: bytearray
    expedited: bool = False
    sized: bool = True  # expedited: the request gives its size (s)
    done: bool = False  # segmented: the last segment sent
    toggle: int = 0  # the toggle bit of the next segment (a server answers a segment with its bit)
    syncs: int = 0  # SYNCs before its last request frame


class _Decoder:
    """Downloads as the servers take them (plant_py/canopen/sdo.py, controller_c/src/sdo_server.c):
    a request that ends a download on the server ends it here."""

    def __init__(self) -> None:
        self.pending: dict[int, _Transfer] = {}  # node -> request waiting for its answer
        self.out = Downloads()

    def request(self, syncs: int, node: int, d: bytes) -> None:
        if not d:
            return  # no command byte
        ccs = d[0] >> 5
        if ccs == 4:  # abort from the client (of any length)
            self.pending.pop(node, None)
        elif ccs == 6:  # block download: not decoded
            self.out.undecoded += 1
            self.pending.pop(node, None)
        elif len(d) != 8:
            return  # not an SDO frame: the server answers it with an abort
        elif ccs == 1:  # initiate download
            index, sub = d[1] | d[2] << 8, d[3]
            if d[0] & 0x2:  # expedited: n unused bytes when s is set
                sized = bool(d[0] & 0x1)
                data = bytearray(d[4:8 - ((d[0] >> 2) & 3 if sized else 0)])
                self.pending[node] = _Transfer(index, sub, data, True, sized, syncs=syncs)
            else:  # segmented: the SYNCs of its last segment count
                self.pending[node] = _Transfer(index, sub, bytearray())
        elif ccs == 0:  # download segment
            self._segment(syncs, node, d)
        else:  # an upload (2, 3) or a command the server refuses: it ends the download
            self.pending.pop(node, None)

    def _segment(self, syncs: int, node: int, d: bytes) -> None:
        tr = self.pending.get(node)
        if tr is None:
            return
        if tr.expedited or tr.done or (d[0] >> 4) & 1 != tr.toggle:  # out of order: the server aborts
            self.out.undecoded += 1
            del self.pending[node]
            return
        tr.data += d[1:8 - ((d[0] >> 1) & 7)]
        tr.done = bool(d[0] & 1)
        tr.toggle ^= 1
        tr.syncs = syncs

    def response(self, t_ns: int, syncs: int, node: int, d: bytes) -> None:
        tr = self.pending.get(node)
        if tr is None or len(d) != 8:
            return
        scs = d[0] >> 5
        if scs == 4:  # abort
            del self.pending[node]
        elif _confirms(tr, scs, d):
            self._accept(t_ns, syncs, node, tr)

    def _accept(self, t_ns: int, syncs: int, node: int, tr: _Transfer) -> None:
        del self.pending[node]
        raw = bytes(tr.data)
        self.out.accepted.append(Accepted(t_ns, syncs, tr.syncs, node, tr.index, tr.sub, raw, tr.sized))


def _confirms(tr: _Transfer, scs: int, d: bytes) -> bool:
    """Whether a server's answer confirms the whole transfer."""
    if tr.expedited:  # the initiate's answer, for its object
        return scs == 3 and (d[1] | d[2] << 8, d[3]) == (tr.index, tr.sub)
    return tr.done and scs == 1 and (d[0] >> 4) & 1 != tr.toggle  # the last segment's answer: its bit


def downloads(frames: Iterable[Frame], nodes: set[int]) -> Downloads:
    """Every download to one of the nodes that its server confirmed, in bus order."""
    dec = _Decoder()
    syncs = 0
    t0: int | None = None
    for t_ns, cid, data, _tx in frames:
        node = cid & 0x7F  # node IDs are 1..127
        if cid == SYNC_ID:
            syncs += 1
            t0 = t_ns if t0 is None else t0
        elif node not in nodes:
            continue
        elif cid - node == SDO_RX_BASE:
            dec.request(syncs, node, data)
        elif cid - node == SDO_TX_BASE:
            dec.response(t_ns, syncs, node, data)
    dec.out.t0_ns = t0 or 0
    return dec.out


# -- the timeline: the registry's names, groups and cycle rules ----------------------------------

def _value(dtype: int, raw: bytes, sized: bool) -> float | int | None:
    """The value of raw as dtype; not sized: the first bytes of 4 that dtype takes (as the servers
    take an expedited write without its size)."""
    fmt = _FMT.get(dtype)
    if fmt is not None and not sized:
        raw = raw[:struct.calcsize(fmt)]
    if fmt is None or len(raw) != struct.calcsize(fmt):
        return None
    v = struct.unpack(fmt, raw)[0]
    return float(v) if fmt in ("<d", "<f") else int(v)


class _Apply:
    def __init__(self, reg: Registry, initial: Mapping[str, float | int], t0_ns: int,
                 dt_s: float | None) -> None:
        self.reg, self.t0_ns, self.dt_s = reg, t0_ns, dt_s
        self.current: dict[str, float | int] = dict(initial)
        self.staged: dict[tuple[int, str], dict[str, float | int]] = {}
        self.at_s: dict[tuple[int, str], float] = {}  # a group's apply-at time (REQUEST)
        self.rows: list[tuple[int, int, dict[str, Any]]] = []  # (cycle, rule's rank, entry)
        self.unknown = 0

    def accept(self, a: Accepted) -> None:
        p = self.reg.params.get((a.node, a.index, a.sub))
        value = None if p is None else _value(p.dtype, a.raw, a.sized)
        if p is None or value is None:
            self.unknown += 1
            return
        key = (a.node, p.group)
        if p.apply_at:
            self.at_s[key] = float(value)
        elif p.commit:
            staged = self.staged.pop(key, {})
            if value == 1:
                for name, v in staged.items():
                    self._entry(a, p, name, v)
        elif key in self.reg.groups_with_commit():
            self.staged.setdefault(key, {})[p.name] = value
        else:
            self._entry(a, p, p.name, value)

    def _when(self, a: Accepted, p: Param) -> tuple[int, float]:
        """(cycle, t_s) of a change by p's rule (module doc)."""
        if p.acts == ANSWER:
            return a.syncs_answer + 1, (a.t_ns - self.t0_ns) / 1e9
        if self.dt_s is None:
            raise ValueError(f"timeline: {p.name} acts by SYNC number and needs dt_s (the SYNC period)")
        # 0-based: the SYNC after those recorded before the last request, or the apply-at time's
        # (0: none; the SYNC k dt within 1e-6 of a cycle counts as at or after it)
        at_s = self.at_s.get((a.node, p.group), 0.0)
        row = max(a.syncs_request, math.ceil(at_s / self.dt_s - 1e-6))
        return row + 1, round(row * self.dt_s, 9)

    def _entry(self, a: Accepted, p: Param, name: str, value: float | int) -> None:
        cycle, t_s = self._when(a, p)
        self.rows.append((cycle, int(p.acts != ANSWER), {
            "t_s": t_s, "cycle": cycle, "node": a.node, "key": name, "old": self.current.get(name),
            "new": value, "source": "sdo"}))
        self.current[name] = value


def timeline(frames: Iterable[Frame], reg: Registry, initial: Mapping[str, float | int] | None = None,
             dt_s: float | None = None) -> Timeline:
    """The accepted writes of a recording as timeline entries, by cycle (in a cycle the ANSWER
    rule's entries first, each in bus order). ``initial`` gives the values before the run (the
    "old" of a key's first change; None when not given); ``dt_s``, the SYNC period, is needed
    by the REQUEST rule."""
    got = downloads(frames, reg.nodes())
    app = _Apply(reg, initial or {}, got.t0_ns, dt_s)
    for a in got.accepted:
        app.accept(a)
    rows = sorted(app.rows, key=lambda r: r[:2])  # stable: bus order within a cycle and rule
    return Timeline([e for _c, _r, e in rows], app.unknown, got.undecoded)


def run_timeline(frames: Iterable[Frame], cfg: ControllerConfig) -> Timeline:
    """The controller's changes in a run of the controller configured by cfg (its SDO node, its
    drives' nodes, its values before the run as the "old" of the first changes)."""
    reg = default_registry(cfg.sdo_node_id, [ch.node_id for ch in cfg.channels])
    return timeline(frames, reg, flat_values(cfg))


def load_timeline(frames: Iterable[Frame], node_ids: Sequence[int], dt_s: float,
                  initial: Sequence[Any] = ()) -> list[dict[str, Any]]:
    """The drives' plant changes (0x2300, keys J ... friction) with the cycle each applies at.
    ``initial``: the channels' plant parameters at the start (plant_py.model.ChannelParams)."""
    reg = Registry()
    add_drives(reg, node_ids)
    return timeline(frames, reg, drive_values(node_ids, initial), dt_s).entries


def summary_timeline(frames: Iterable[Frame], cfg: ControllerConfig,
                     plant_channels: Sequence[Any] = ()) -> list[dict[str, Any]]:
    """summary.json's "param_timeline": the controller's changes and the drives' plant changes
    over SDO (rig tune, rig load, scheduled events) of a run of cfg, by cycle."""
    nodes = [ch.node_id for ch in cfg.channels]
    reg = default_registry(cfg.sdo_node_id, nodes)
    add_drives(reg, nodes)
    initial = {**flat_values(cfg), **drive_values(nodes, plant_channels)}
    return timeline(frames, reg, initial, cfg.dt_s).entries


def entry_channels(entry: Mapping[str, Any], n_channels: int = 4) -> tuple[int, ...]:
    """The channels an entry concerns: N for "chN.*" / "driveN.*", every one for a global key."""
    who = str(entry["key"]).partition(".")[0]
    for prefix in ("ch", "drive"):
        if who.startswith(prefix) and who[len(prefix):].isdigit():
            return (int(who[len(prefix):]),)
    return tuple(range(1, n_channels + 1))


def _fmt(v: float | int | None) -> str:
    return "?" if v is None else str(v)  # a float's shortest repr


def log_line(entry: Mapping[str, Any]) -> str:
    """The /log text of an entry: "ch2 kp 2.5 → 3.0 at cycle 123", "drive2 J 0.004 → 0.006 at cycle 126"."""
    key = str(entry["key"])
    who, _, what = key.partition(".") if "." in key else ("controller", "", key)
    return f"{who} {what} {_fmt(entry['old'])} → {_fmt(entry['new'])} at cycle {entry['cycle']}"


__all__ = ["ANSWER", "DRIVE_KEYS", "REQUEST", "Accepted", "Downloads", "Param", "Registry", "REGISTRY_HOOKS",
           "Timeline", "add_controller", "add_drives", "default_registry", "downloads", "drive_values",
           "entry_channels", "load_timeline", "log_line", "run_timeline", "summary_timeline", "timeline"]
