"""Bus recording: a raw .canlog streamed during the run, one MCAP file at the end.

During the run a rig.busrecorder process streams every frame to a raw
``.canlog`` (24 bytes a frame: kernel receive time + struct can_frame, flushed
each second); afterwards :meth:`Recorder.finish` decodes them with the DBC-derived
codec and writes an MCAP file with JSON schemas (Foxglove reads it directly):

* ``/can``            every raw frame (id, dlc, data hex, direction)
* ``/sync``           SYNC counter and cycle index k (k = 1 is t = 0)
* ``/chN/feedback``   encoder counts, status, sync counter
* ``/chN/command``    voltage, sync counter, flags
* ``/chN/truth``      emulator's true velocity and acceleration
* ``/chN/reference``  velocity reference sent by the host
* ``/chN/heartbeat``, ``/chN/emcy``, ``/nmt``
* ``/malformed``      frames that did not decode (counted, kept raw)
* ``/platform/pose``  a platform scenario's cockpit pose per cycle, measured (forward kinematics of
  the counts) and the cue's reference, mm and degrees (rig.record.pose)
* ``/platform/scene`` the same pose as a foxglove.SceneUpdate: base, cockpit, jacks (Foxglove's 3D panel)

Metadata records hold the scenario, the controller config and versions. A
harness killed with SIGKILL still leaves the .canlog on disk:
``rig recover RUN_DIR`` turns it into an MCAP.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from mcap.writer import Writer

from protocol import ProtocolError, protocol
from rig.record import params
from rig.record.canlog import Frame, canlog_records, decode_records

_SIGNAL_KEYS: dict[str, tuple[str, ...]] = {
    "feedback": ("counts", "status", "sync_counter"),
    "command": ("voltage_V", "sync_counter", "flags"),
    "truth": ("velocity_rad_s", "acceleration_rad_s2"),
    "reference": ("velocity_rad_s", "sync_counter"),
    "heartbeat": ("state",),
    "emcy": ("error_code", "error_register", "vendor"),
}
# /platform/pose (rig.record.pose.pose_fields): measured and reference pose, cycle index k
POSE_KEYS: dict[str, str] = {**{f"{d}{suffix}{unit}": "number" for suffix in ("", "_ref")
                                for d, unit in (("heave", "_mm"), ("roll", "_deg"), ("pitch", "_deg"),
                                                ("yaw", "_deg"))}, "k": "integer"}
_INT_KINDS = {"feedback": (0, 1, 2), "command": (1, 2), "reference": (1,), "heartbeat": (0,),
              "emcy": (0, 1, 2)}
# The bus-wide kinds (node 0): every field an integer
_BUS_KEYS: dict[str, tuple[str, ...]] = {"sync": ("counter",), "nmt": ("command", "node"),
                                         "step_done": ("counter", "answered")}


def _schema(props: dict[str, str], title: str) -> bytes:
    return json.dumps({"type": "object", "title": title,
                       "properties": {k: {"type": t} for k, t in props.items()}}).encode()


_RAW_PROPS = {"id": "integer", "dlc": "integer", "data": "string", "dir": "string"}
Schema = tuple[str, bytes]  # (schema name, JSON schema)
RAW_SCHEMA: Schema = ("CanFrame", _schema(_RAW_PROPS, "CanFrame"))  # /can
MALFORMED_SCHEMA: Schema = ("MalformedFrame", _schema(_RAW_PROPS, "MalformedFrame"))  # /malformed
# (topic, schema name, schema, log time ns, JSON payload): one message of the recording
Message = tuple[str, str, bytes, int, bytes]


@cache
def kind_schema(kind: str) -> Schema:
    """The schema of a decoded topic's messages: its fields (integer or number, as decode() makes
    them) and the cycle index k."""
    if kind in _BUS_KEYS:
        props = dict.fromkeys(_BUS_KEYS[kind], "integer")
    else:
        ints = _INT_KINDS.get(kind, ())
        props = {k: ("integer" if i in ints else "number") for i, k in enumerate(_SIGNAL_KEYS[kind])}
    props["k"] = "integer"
    return (kind.capitalize(), _schema(props, kind.capitalize()))


def topic_of(kind: str, node: int) -> str:
    return f"/{kind}" if node == 0 else f"/ch{node}/{kind}"


def run_topics(node_ids: Iterable[int]) -> list[tuple[str, Schema]]:
    """Every topic a run on these nodes records but /malformed, with its schema (the live view
    advertises them before the first frame, so a client can subscribe before the data flows)."""
    out = [("/can", RAW_SCHEMA)] + [(topic_of(k, 0), kind_schema(k)) for k in _BUS_KEYS]
    out += [(topic_of(k, n), kind_schema(k)) for n in node_ids for k in _SIGNAL_KEYS]
    return [*out, ("/log", ("foxglove.Log", FOXGLOVE_LOG_SCHEMA))]


class TopicDecoder:
    """Frames to the recording's messages, one frame at a time: the one decode behind the MCAP
    file (write_mcap, after the run) and the live view (rig.record.live, during it).

    ``live_log``: also the /log messages, each as soon as the frames pass its time (the MCAP writes
    /log at the end instead, sorted, from log_entries: the same entries)."""

    def __init__(self, metadata: dict[str, dict[str, str]] | None = None, live_log: bool = False) -> None:
        self.k = 0  # SYNCs seen: the cycle index of what follows
        self.emcy: list[tuple[int, int, dict[str, Any]]] = []
        self.metadata, self.live_log = metadata or {}, live_log
        self._pending: list[tuple[int, int, str, str]] | None = None  # scheduled /log entries not yet due

    def frame(self, t_ns: int, can_id: int, data: bytes, tx: bool) -> list[Message]:
        t = max(t_ns, 0)
        # json.dumps's own output for these four fields, formatted directly (two messages per
        # frame: this is the loop a recording's time goes to, 30-50x slower in the VM)
        raw = (f'{{"id": {can_id}, "dlc": {len(data)}, "data": "{data.hex()}", '
               f'"dir": "{"tx" if tx else "rx"}"}}').encode()
        out: list[Message] = []
        if self._pending:
            out += self._due(t)
        out.append(("/can", *RAW_SCHEMA, t, raw))
        dec = decode(can_id, data)
        if dec is None:
            out.append(("/malformed", *MALFORMED_SCHEMA, t, raw))
            return out
        kind, node, fields = dec
        if kind == "sync":
            self.k += 1
            if self.live_log and self._pending is None:
                self._pending = scheduled_log(t_ns, self.metadata)
        elif kind == "emcy":
            self.emcy.append((t_ns, node, fields))
        fields["k"] = self.k
        out.append((topic_of(kind, node), *kind_schema(kind), t, json.dumps(fields).encode()))
        if kind == "emcy" and self.live_log:
            entry = emcy_log(t_ns, node, fields)
            out.append(("/log", "foxglove.Log", FOXGLOVE_LOG_SCHEMA, *_log_payload(entry)))
        return out

    def _due(self, t: int) -> list[Message]:
        assert self._pending is not None
        n = next((i for i, e in enumerate(self._pending) if e[0] > t), len(self._pending))
        due, self._pending = self._pending[:n], self._pending[n:]
        return [("/log", "foxglove.Log", FOXGLOVE_LOG_SCHEMA, *_log_payload(e)) for e in due]

    def flush(self) -> list[Message]:
        """The /log entries still scheduled (a live run that ended before their time)."""
        return self._due(1 << 62) if self._pending else []


@dataclass
class Recorder:
    """The frames of one run and its metadata; finish() writes the MCAP (call it from a finally).

    Frames come from the .canlog that a rig.busrecorder process streamed during the run.
    """

    mcap_path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    tx_ids: frozenset[int] = frozenset()  # IDs this host sends itself (marked "tx")
    raw: list[tuple[int, bytes]] = field(default_factory=list)
    finished: bool = False

    def __post_init__(self) -> None:
        self.mcap_path.parent.mkdir(parents=True, exist_ok=True)

    def load_canlog(self, path: Path) -> None:
        """Take the frames of a .canlog (a partial last record, as a kill leaves it, is ignored)."""
        self.raw.extend(canlog_records(path))

    @property
    def frames(self) -> list[Frame]:
        """Decoded (t_ns, can_id, payload, tx) in bus order."""
        return decode_records(self.raw, self.tx_ids)

    def finish(self) -> Path:
        """Write the MCAP (idempotent). Returns its path."""
        if self.finished:
            return self.mcap_path
        write_mcap(self.mcap_path, self.frames, self.metadata)
        self.finished = True
        return self.mcap_path


def decode(can_id: int, data: bytes) -> tuple[str, int, dict[str, Any]] | None:
    """(kind, node, fields) of one frame, or None when unknown/malformed."""
    p = protocol()
    cls = p.classify(can_id)
    if cls is None:
        return None
    kind, node = cls
    try:
        if kind == "sync":
            return ("sync", 0, {"counter": p.sync.unpack_raw(data)[0]})
        if kind == "nmt":
            cmd, target = p.nmt.unpack_raw(data)
            return ("nmt", 0, {"command": cmd, "node": target})
        if kind == "step_done":  # lock-step end-of-answer marker: counter, answered nodes (bit i)
            counter, answered = p.step_done.unpack_raw(data)
            return ("step_done", 0, {"counter": int(counter), "answered": int(answered)})
        vals = p.kinds[kind].unpack(data)
    except ProtocolError:
        return None
    ints = _INT_KINDS.get(kind, ())
    keys = _SIGNAL_KEYS[kind]
    fields = {k: (int(v) if i in ints else float(v)) for i, (k, v) in enumerate(zip(keys, vals, strict=True))}
    return (kind, node, fields)


# Foxglove's well-known log message (foxglove.Log, JSON encoding): levels 1 debug .. 5 fatal.
FOXGLOVE_LOG_SCHEMA = json.dumps({
    "title": "foxglove.Log", "type": "object",
    "properties": {
        "timestamp": {"type": "object",
                      "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "level": {"type": "integer"}, "message": {"type": "string"}, "name": {"type": "string"},
        "file": {"type": "string"}, "line": {"type": "integer"},
    },
}).encode()
LOG_INFO, LOG_WARNING, LOG_ERROR = 2, 3, 4


def _obj(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


_NUM = {"type": "number"}
_VEC3 = _obj("foxglove.Vector3", {k: _NUM for k in "xyz"})
_POSE3 = _obj("foxglove.Pose", {"position": _VEC3, "orientation": _obj("foxglove.Quaternion",
                                                                        {k: _NUM for k in "xyzw"})})
_COLOR = _obj("foxglove.Color", {k: _NUM for k in "rgba"})
_TIME = _obj("time", {"sec": {"type": "integer"}, "nsec": {"type": "integer"}})
# Foxglove's well-known 3D scene message (foxglove.SceneUpdate, JSON encoding): written here as the
# subset of its fields /platform/scene uses (entities of cubes and a line list); Foxglove picks the
# message type by the schema's name.
FOXGLOVE_SCENE_UPDATE_SCHEMA = json.dumps(_obj("foxglove.SceneUpdate", {
    "deletions": {"type": "array", "items": _obj("foxglove.SceneEntityDeletion", {
        "timestamp": _TIME, "type": {"type": "integer"}, "id": {"type": "string"}})},
    "entities": {"type": "array", "items": _obj("foxglove.SceneEntity", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "frame_locked": {"type": "boolean"},
        "cubes": {"type": "array", "items": _obj("foxglove.CubePrimitive", {
            "pose": _POSE3, "size": _VEC3, "color": _COLOR})},
        "lines": {"type": "array", "items": _obj("foxglove.LinePrimitive", {
            "type": {"type": "integer"}, "pose": _POSE3, "thickness": _NUM,
            "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": _VEC3},
            "color": _COLOR})},
    })},
})).encode()


def scheduled_log(t0_ns: int, metadata: dict[str, dict[str, str]]) -> list[tuple[int, int, str, str]]:
    """(log time ns, level, source name, text) of the scenario's scheduled events and faults, in
    plant time from the first SYNC (t0_ns), as the emulator applies them; sorted."""
    from plant_py.config import load_plant_section, parse_scenario_text
    from plant_py.errors import PlantError

    out: list[tuple[int, int, str, str]] = []
    text = metadata.get("scenario", {}).get("text")
    if not text:
        return out
    try:
        plant = load_plant_section(parse_scenario_text(text, "recording").get("plant", {}), "recording")
    except PlantError:
        return out
    for e in plant.events:
        out.append((t0_ns + round(e.t_s * 1e9), LOG_INFO, "event",
                    f"t = {e.t_s:g} s: set {e.changes} on channel(s) {list(e.channels)}"))
    for f in plant.faults:
        out.append((t0_ns + round(f.t_s * 1e9), LOG_WARNING, "fault", f"t = {f.t_s:g} s: {f.kind} on "
                    f"channel(s) {list(f.channels)} for {f.duration_s:g} s"))
        out.append((t0_ns + round((f.t_s + f.duration_s) * 1e9), LOG_INFO, "fault",
                    f"t = {f.t_s + f.duration_s:g} s: {f.kind} ends"))
    return sorted(out)


def emcy_log(t_ns: int, node: int, fields: dict[str, Any]) -> tuple[int, int, str, str]:
    """The /log entry of one EMCY frame."""
    code, reg = fields["error_code"], fields["error_register"]
    return (max(t_ns, 0), LOG_ERROR, f"node {node}",
            f"EMCY error code 0x{code:04X}, error register 0x{reg:02X}")


def _log_payload(entry: tuple[int, int, str, str]) -> tuple[int, bytes]:
    """(log time ns, foxglove.Log JSON) of a /log entry."""
    t_log, level, name, text = entry
    return t_log, json.dumps({"timestamp": {"sec": t_log // 1_000_000_000, "nsec": t_log % 1_000_000_000},
                              "level": level, "message": text, "name": name, "file": "", "line": 0}).encode()


def log_entries(frames: Iterable[Frame], metadata: dict[str, dict[str, str]],
                emcy: list[tuple[int, int, dict[str, Any]]] | None = None) -> list[tuple[int, int, str, str]]:
    """(log time ns, level, source name, text) of what happened in a run: the scenario's scheduled
    events and faults (scheduled_log) and every EMCY frame. For /log (foxglove.Log), so a Foxglove
    log panel shows them beside the plots."""
    frames = list(frames)
    sync_id = protocol().sync.frame_id
    t0 = next((t for t, cid, data, _tx in frames if cid == sync_id and len(data) == 1), None)
    out = scheduled_log(t0, metadata) if t0 is not None else []
    if t0 is not None:  # the drives' plant changes over SDO (rig load, scheduled events): rig.record.params
        out += _load_entries(frames, metadata, t0, _plant_channels(metadata))
    if emcy is None:  # (t_ns, node, fields) of the EMCY frames: write_mcap has them decoded already
        emcy = []
        for t_ns, cid, data, _tx in frames:
            dec = decode(cid, data)
            if dec is not None and dec[0] == "emcy":
                emcy.append((t_ns, dec[1], dec[2]))
    out += [emcy_log(t_ns, node, fields) for t_ns, node, fields in emcy]
    if t0 is not None:
        for entry in _param_timeline(frames, metadata):  # accepted SDO changes (rig.record.params)
            out.append((t0 + round(entry["t_s"] * 1e9), LOG_INFO, "tune", params.log_line(entry)))
    return sorted(out)


def _param_timeline(frames: list[Frame], metadata: dict[str, dict[str, str]]) -> list[dict[str, Any]]:
    """The run's parameter timeline, with the controller config of the metadata (its defaults
    when there is none or it does not parse)."""
    from rig.errors import ConfigError
    from rig.inputs import ctrlconfig

    md = metadata.get("controller_config", {})
    try:
        cfg = ctrlconfig.loads(md.get("text", ""), md.get("path", "<recording>"))
    except ConfigError:
        cfg = ctrlconfig.loads("", "<defaults>")
    return params.run_timeline(frames, cfg).entries


def _load_entries(frames: list[Frame], metadata: dict[str, dict[str, str]], t0: int,
                  initial: Sequence[Any]) -> list[tuple[int, int, str, str]]:
    run = metadata.get("run", {})
    try:
        dt_s = float(run.get("dt_s", "0.02"))
        nodes = [int(n) for n in run.get("nodes", "1,2,3,4").split(",")]
    except ValueError:
        return []
    return [(t0 + round(e["t_s"] * 1e9), LOG_INFO, "sdo", params.log_line(e))
            for e in params.load_timeline(frames, nodes, dt_s, initial)]


def _plant_channels(metadata: dict[str, dict[str, str]]) -> Sequence[Any]:
    """The recorded scenario's [plant] channels (the values before any SDO change); () if none."""
    from plant_py.config import load_plant_section, parse_scenario_text
    from plant_py.errors import PlantError

    text = metadata.get("scenario", {}).get("text")
    if not text:
        return ()
    try:
        doc = parse_scenario_text(text, "recording")
        return load_plant_section(doc.get("plant", {}), "recording").channels
    except PlantError:
        return ()


def write_mcap(path: Path, frames: Iterable[Frame],
               metadata: dict[str, dict[str, str]]) -> None:
    tmp = path.with_suffix(".mcap.part")
    frames = list(frames)
    with open(tmp, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="actuator-hil rig")
        chans: dict[str, int] = {}

        def channel(topic: str, title: str, schema: bytes) -> int:
            sid = w.register_schema(name=title, encoding="jsonschema", data=schema)
            chans[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            return chans[topic]

        channel("/can", *RAW_SCHEMA)
        dec = TopicDecoder()
        for t_ns, can_id, data, tx in frames:
            for topic, title, schema, t, payload in dec.frame(t_ns, can_id, data, tx):
                cid = chans.get(topic) or channel(topic, title, schema)
                w.add_message(cid, log_time=t, publish_time=t, data=payload)
        logs = log_entries(frames, metadata, dec.emcy)
        why = _write_platform(w, channel, frames, metadata)
        if why:
            t_why = frames[-1][0] if frames else 0
            logs.append((max(t_why, 0), LOG_WARNING, "platform", why))
        log_sid = w.register_schema(name="foxglove.Log", encoding="jsonschema", data=FOXGLOVE_LOG_SCHEMA)
        log_cid: int | None = None
        for entry in logs:
            if log_cid is None:
                log_cid = w.register_channel(topic="/log", message_encoding="json", schema_id=log_sid)
            t_log, payload = _log_payload(entry)
            w.add_message(log_cid, log_time=t_log, publish_time=t_log, data=payload)
        for name, md in metadata.items():
            w.add_metadata(name, {k2: str(v2) for k2, v2 in md.items()})
        w.finish()
    tmp.replace(path)


def _write_platform(w: Writer, channel: Any, frames: list[Frame],
                    metadata: dict[str, dict[str, str]]) -> str | None:
    """/platform/pose and /platform/scene of a platform run (rig.record.pose); the reason when a
    platform run has none (for /log), else None."""
    from rig.record import pose

    track = pose.pose_track(frames, metadata)
    if not isinstance(track, pose.PoseTrack):
        return track
    pose_cid = channel("/platform/pose", "PlatformPose", _schema(POSE_KEYS, "PlatformPose"))
    sid = w.register_schema(name="foxglove.SceneUpdate", encoding="jsonschema",
                            data=FOXGLOVE_SCENE_UPDATE_SCHEMA)
    scene_cid = w.register_channel(topic="/platform/scene", message_encoding="json", schema_id=sid)
    for k in range(track.q.shape[0]):
        t = max(int(track.t_ns[k]), 0)
        w.add_message(pose_cid, log_time=t, publish_time=t,
                      data=json.dumps(pose.pose_fields(track, k)).encode())
        w.add_message(scene_cid, log_time=t, publish_time=t,
                      data=json.dumps(pose.scene_update(track, k)).encode())
    return None


def read_topics(path: Path) -> dict[str, list[dict[str, Any]]]:
    """All decoded messages of an MCAP recording, by topic (for scoring, tests and reports)."""
    from mcap.reader import make_reader

    out: dict[str, list[dict[str, Any]]] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for _sch, chan, msg in reader.iter_messages():
            out.setdefault(chan.topic, []).append(json.loads(msg.data))
    return out


def read_metadata(path: Path) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}


__all__ = ["Message", "Recorder", "TopicDecoder", "decode", "kind_schema", "read_metadata", "read_topics",
           "run_topics", "write_mcap"]
