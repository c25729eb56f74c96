"""Standard CAN log formats through python-can's own readers and writers (never by hand).

Frames are the rig's recording tuples ``(t_ns, can_id, payload, tx)`` (rig.record.mcapfile). Writers:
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


__all__ = ["FORMATS", "Frame", "LogFormatError", "format_of", "from_message", "read_log", "to_message",
           "unknown_ids", "write_log"]
