"""Run folders to and from standard CAN logs: `rig export` and `rig import` (readers and writers
of each format are rig.record.logformats, through python-can)."""

from __future__ import annotations

from pathlib import Path

from rig.record.logformats import LogFormatError, format_of, read_log, unknown_ids, write_log


def export_run(run_dir: Path, fmt: str, out: Path | None = None) -> tuple[Path, int]:
    """Convert a run folder's recording to a standard log format; returns (file, frames)."""
    from rig.report.data import read_frames

    key = format_of(Path(f"x.{fmt}"), fmt)
    frames, _meta, _src, _notes = read_frames(run_dir)
    dest = out or (run_dir / f"recording.{key}")
    return dest, write_log(dest, frames, key)


def _legacy_hint(unk: dict[int, int]) -> str:
    """A note when the unknown IDs look like the references before they moved (rig.record.legacy)."""
    if any(0x301 <= i <= 0x37F for i in unk):
        return ("; 0x300+n were the host's references before they moved to 0x680+n "
                "(docs/architecture.md): rewrite those IDs in the log to import it")
    return ""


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

    from rig.record.mcapfile import write_mcap
    from rig.report.data import from_frames
    from rig.report.suite import case_from_rundata

    frames = read_log(log, fmt)
    unk = unknown_ids(frames)
    if unk:
        if not ignore_unknown:
            ids = ", ".join(f"0x{i:03X} ({n}x)" for i, n in sorted(unk.items())[:8])
            raise LogFormatError(
                f"{log}: {sum(unk.values())} frames with IDs outside the rig's DBC: {ids}"
                f"{' …' if len(unk) > 8 else ''} (--ignore-unknown drops them){_legacy_hint(unk)}"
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
        from rig.inputs import scenario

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


__all__ = ["export_run", "import_log"]
