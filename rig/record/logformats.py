"""Standard CAN log formats through python-can's own readers and writers (never by hand).

Frames are the rig's recording tuples ``(t_ns, can_id, payload, tx)`` (rig.recording). Writers:
candump ``-L`` (``.log``, can.CanutilsLogWriter), Vector ASC (``.asc``), BLF (``.blf``) and
python-can CSV (``.csv``). Readers: candump ``.log`` and ``.asc`` (and ``.blf``/``.csv``, which
python-can also reads). A file that is missing, empty of frames or in a format python-can does not
know is a :class:`LogFormatError` naming the file (exit status 2).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import can

from rig.errors import ConfigError

Frame = tuple[int, int, bytes, bool]  # (t_ns, can_id, payload, tx)

WRITERS = {"log": can.CanutilsLogWriter, "asc": can.ASCWriter, "blf": can.BLFWriter, "csv": can.CSVWriter}
READERS = {"log": can.CanutilsLogReader, "asc": can.ASCReader, "blf": can.BLFReader, "csv": can.CSVReader}
FORMATS = tuple(WRITERS)
_EFF_FLAG = 0x80000000


class LogFormatError(ConfigError):
    """A CAN log file that cannot be read or written (unknown format, unreadable, no frames)."""


def format_of(path: Path, fmt: str | None = None) -> str:
    """The format key of a log file: ``fmt`` if given, else from the file's suffix."""
    key = (fmt or path.suffix.lstrip(".")).lower()
    if key not in WRITERS:
        raise LogFormatError(f"{path}: unknown CAN log format {key!r} (known: {', '.join(FORMATS)})")
    return key


def to_message(
    t_ns: int, can_id: int, data: bytes, tx: bool, channel: str | int | None = None
) -> can.Message:
    """One rig frame as a python-can Message (29-bit IDs keep the EFF flag in can_id)."""
    ext = bool(can_id & _EFF_FLAG)
    return can.Message(
        timestamp=t_ns / 1e9,
        arbitration_id=can_id & 0x1FFFFFFF if ext else can_id,
        is_extended_id=ext,
        data=data,
        is_rx=not tx,
        channel=channel,
    )


def from_message(msg: can.Message) -> Frame | None:
    """A python-can Message as a rig frame; error and remote frames give None."""
    if msg.is_error_frame or msg.is_remote_frame:
        return None
    cid = msg.arbitration_id | _EFF_FLAG if msg.is_extended_id else msg.arbitration_id
    return (int(round(msg.timestamp * 1e9)), cid, bytes(msg.data), not msg.is_rx)


def write_log(path: Path, frames: Iterable[Frame], fmt: str | None = None, channel: str = "vcan0") -> int:
    """Write frames with python-can's writer for the format; returns the number written."""
    key = format_of(path, fmt)
    path.parent.mkdir(parents=True, exist_ok=True)
    ch: str | int = channel if key == "log" else 1
    n = 0
    try:
        writer = WRITERS[key](str(path), channel=ch) if key != "csv" else WRITERS[key](str(path))
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot write: {exc}") from None
    try:
        for t_ns, cid, data, tx in frames:
            writer.on_message_received(to_message(t_ns, cid, data, tx, ch if key == "log" else None))
            n += 1
    finally:
        writer.stop()
    return n


def read_log(path: Path, fmt: str | None = None) -> list[Frame]:
    """Frames of a CAN log through python-can's reader for its format, in file order."""
    key = format_of(path, fmt)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such CAN log file")
    out: list[Frame] = []
    try:
        reader = READERS[key](str(path))
        try:
            for msg in reader:
                fr = from_message(msg)
                if fr is not None:
                    out.append(fr)
        finally:
            stop = getattr(reader, "stop", None)
            if stop is not None:
                stop()
    except (ValueError, KeyError, IndexError, OSError, UnicodeDecodeError, can.CanError) as exc:
        raise LogFormatError(f"{path}: not a readable {key} CAN log: {exc}") from None
    except Exception as exc:  # python-can's BLF reader raises its own errors on junk  # noqa: BLE001
        raise LogFormatError(f"{path}: not a readable {key} CAN log: {exc}") from None
    if not out:
        raise LogFormatError(f"{path}: no CAN frames in this {key} log")
    return out


def unknown_ids(frames: Sequence[Frame]) -> dict[int, int]:
    """IDs outside the rig's DBC (with their counts)."""
    from protocol import protocol

    p = protocol()
    out: dict[int, int] = {}
    for _t, cid, _d, _tx in frames:
        if p.classify(cid) is None:
            out[cid] = out.get(cid, 0) + 1
    return out


# --- rig export / rig import ---------------------------------------------------------------------


def export_run(run_dir: Path, fmt: str, out: Path | None = None) -> tuple[Path, int]:
    """Convert a run folder's recording to a standard log format; returns (file, frames)."""
    from rig.report.data import read_frames

    key = format_of(Path(f"x.{fmt}"), fmt)
    frames, _meta, _src, _notes = read_frames(run_dir)
    dest = out or (run_dir / f"recording.{key}")
    return dest, write_log(dest, frames, key)


def import_log(
    log: Path,
    out_dir: Path,
    scenario_path: Path | None = None,
    ignore_unknown: bool = False,
    fmt: str | None = None,
) -> Path:
    """A run folder from a candump/ASC (or BLF/CSV) log of a real bus, that `rig report` understands.

    Unknown IDs (outside the rig's DBC) are an error naming the file and the IDs unless
    ignore_unknown, then they are dropped. The folder gets recording.log (candump, python-can),
    recording.mcap (with the scenario's text as metadata when one is given) and summary.json.
    """
    import json

    from rig.recording import write_mcap
    from rig.report.data import from_frames
    from rig.report.suite import case_from_rundata

    frames = read_log(log, fmt)
    unk = unknown_ids(frames)
    if unk:
        if not ignore_unknown:
            ids = ", ".join(f"0x{i:03X} ({n}x)" for i, n in sorted(unk.items())[:8])
            raise LogFormatError(
                f"{log}: {sum(unk.values())} frames with IDs outside the rig's DBC: {ids}"
                f"{' …' if len(unk) > 8 else ''} (--ignore-unknown drops them)"
            )
        frames = [f for f in frames if f[1] not in unk]
    if not any(f[1] == 0x080 and len(f[2]) == 1 for f in frames):
        raise LogFormatError(f"{log}: no SYNC frame (0x080) of the rig's protocol in this log")
    frames.sort(key=lambda f: f[0])
    from protocol import protocol

    ref_ids = {protocol().frame_id("reference", n) for n in range(1, 5)}
    frames = [(t, c, d, c in ref_ids) for t, c, d, _tx in frames]
    meta: dict[str, dict[str, str]] = {
        "run": {"scenario": log.stem, "mode": "imported", "imported_from": str(log)}
    }
    scn = None
    if scenario_path is not None:
        from rig import scenario

        scn = scenario.load(scenario_path)
        meta["run"]["scenario"] = scn.name
        meta["scenario"] = {
            "path": str(Path(scenario_path).resolve()),
            "text": Path(scenario_path).read_text(),
        }
        meta["controller_config"] = {"path": str(scn.controller), "text": Path(scn.controller).read_text()}
    out_dir.mkdir(parents=True, exist_ok=True)
    write_log(out_dir / "recording.log", frames, "log")
    write_mcap(out_dir / "recording.mcap", frames, meta)
    rd = from_frames(frames, meta["run"]["scenario"], meta, scn, "recording.log", out_dir)
    case = case_from_rundata(rd)
    case["mode"] = "imported"
    (out_dir / "summary.json").write_text(json.dumps(case, indent=2) + "\n")
    return out_dir


__all__ = [
    "FORMATS",
    "Frame",
    "LogFormatError",
    "export_run",
    "format_of",
    "from_message",
    "import_log",
    "read_log",
    "to_message",
    "unknown_ids",
    "write_log",
]
