"""What a report shows about one run, from its recording alone or from the in-process simulation.

:func:`load_run` reads a run folder: the raw ``recording.canlog`` when present (it survives a
crash), else the candump ``recording.log``, else the MCAP's ``/can`` topic; the metadata (scenario
and controller config text, versions) from the MCAP when it is readable. A truncated MCAP gives the
frames up to where it ends. :func:`from_sim` wraps a :class:`rig.sim.closedloop.SimResult`.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from protocol import CMD_SATURATED, FB_FAULT, FB_STUCK, N_CHANNELS, protocol
from rig.errors import ConfigError, RigError
from rig.inputs import ctrlconfig, scenario
from rig.inputs.acceptance import Bounds
from rig.inputs.case import make_case
from rig.inputs.memo import MEMO_RESULTS
from rig.record import params
from rig.record.canlog import read_canlog
from rig.record.extract import CycleData, extract_cycles
from rig.score import metrics
from rig.score.platform import CockpitResult
from rig.score.result import ChannelResult, score_channel, score_cycles, score_platform

REPO = Path(__file__).resolve().parents[2]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Frame = tuple[int, int, bytes, bool]


class RunFolderError(ConfigError):
    """A run folder or recording that cannot be reported on (names the file; exit status 2)."""


@dataclass
class Marker:
    """A scheduled event (t1 is None) or a fault interval on some channels, for the figures."""

    t0_s: float
    t1_s: float | None
    channels: tuple[int, ...]
    label: str


@dataclass
class RunData:
    """Per-cycle arrays [K, 4] (row k is t_k = k dt) and the scores of one run."""

    name: str
    source: str  # "recording", "canlog (recovered)", "simulation", ...
    dt_s: float
    w: FloatArray  # response: plant truth, or encoder velocity where there is no truth
    a: FloatArray
    w_ref: FloatArray
    a_ref: FloatArray
    u_V: FloatArray
    stuck: BoolArray
    fault: BoolArray  # feedback status "fault injected" or feedback missing
    saturated: BoolArray
    v_limit: tuple[float, ...]
    channels: list[ChannelResult]
    response_src: tuple[str, ...]
    cycles_expected: int | None = None
    markers: list[Marker] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    run_dir: Path | None = None
    scn: scenario.Scenario | None = None
    notes: list[str] = field(default_factory=list)
    mode: str = ""
    cockpit: CockpitResult | None = None  # a platform scenario's cockpit (rig.score.platform)

    @property
    def cycles(self) -> int:
        return int(self.w.shape[0])

    @property
    def t_s(self) -> FloatArray:
        return np.arange(self.cycles, dtype=np.float64) * self.dt_s

    @property
    def partial(self) -> bool:
        return self.cycles_expected is not None and self.cycles < self.cycles_expected

    @property
    def passed(self) -> bool:
        return (bool(self.channels) and all(c.passed for c in self.channels) and not self.partial
                and (self.cockpit is None or self.cockpit.passed))


# --- reading recordings --------------------------------------------------------------------------


def read_mcap(path: Path) -> tuple[list[Frame], dict[str, dict[str, str]], bool]:
    """(frames of /can, metadata, complete) of an MCAP; a truncated file gives what it holds."""
    from mcap.records import Channel, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader

    frames: list[Frame] = []
    meta: dict[str, dict[str, str]] = {}
    can_ch: set[int] = set()
    complete = False
    try:
        with open(path, "rb") as fh:
            for rec in StreamReader(fh).records:
                if isinstance(rec, Channel) and rec.topic == "/can":
                    can_ch.add(rec.id)
                elif isinstance(rec, Message) and rec.channel_id in can_ch:
                    m = json.loads(rec.data)
                    frames.append(
                        (rec.log_time, int(m["id"]), bytes.fromhex(m["data"]), m.get("dir") == "tx")
                    )
                elif isinstance(rec, Metadata):
                    meta[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    complete = True
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except Exception as exc:  # mcap raises EndOfFile, InvalidMagic, struct.error on damaged files
        if not frames:
            raise RunFolderError(
                f"{path}: not a readable MCAP recording ({type(exc).__name__}: {exc})"
            ) from None
    return frames, meta, complete


def read_mcap_metadata(path: Path) -> tuple[dict[str, dict[str, str]], bool]:
    """(metadata, complete) of an MCAP from its summary's metadata index, without decoding the
    messages; a file without a footer or that index gets read_mcap's whole read."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is not None and summary.metadata_indexes:
                return {m.name: dict(m.metadata) for m in reader.iter_metadata()}, True
    except Exception:  # noqa: BLE001, S110 - damaged or truncated: the whole read below says how
        pass
    _frames, meta, complete = read_mcap(path)
    return meta, complete


def read_frames(run_dir: Path) -> tuple[list[Frame], dict[str, dict[str, str]], str, list[str]]:
    """(frames, metadata, source, notes) of a run folder; RunFolderError when it has no recording.

    The frames come from the raw recording.canlog where there is one (exact order and timestamps),
    else recording.log, else the MCAP; the metadata always from the MCAP."""
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: no such run folder")
    notes: list[str] = []
    meta: dict[str, dict[str, str]] = {}
    mcap_path = run_dir / "recording.mcap"
    mcap_frames: list[Frame] = []
    canlog = run_dir / "recording.canlog"
    has_canlog = canlog.is_file() and canlog.stat().st_size >= 24
    if mcap_path.is_file():
        try:
            if has_canlog:  # the frames come from the canlog: only the metadata is needed
                meta, complete = read_mcap_metadata(mcap_path)
            else:
                mcap_frames, meta, complete = read_mcap(mcap_path)
            if not complete:
                notes.append(f"{mcap_path.name} is truncated")
        except RunFolderError as exc:
            notes.append(str(exc))
    if has_canlog:
        return read_canlog(canlog, _tx_ids()), meta, "recording.canlog", notes
    cand = run_dir / "recording.log"
    if cand.is_file():
        from rig.record.logformats import read_log

        return read_log(cand), meta, "recording.log", notes
    if mcap_frames:
        return mcap_frames, meta, "recording.mcap", notes
    if notes:
        raise RunFolderError(notes[-1])
    raise RunFolderError(
        f"{run_dir}: no recording in this folder (recording.canlog, recording.log or recording.mcap)"
    )


def _tx_ids() -> frozenset[int]:
    p = protocol()
    return frozenset(p.frame_id("reference", n) for n in range(1, N_CHANNELS + 1))


def scenario_from_metadata(meta: dict[str, dict[str, str]]) -> scenario.Scenario | None:
    """The scenario a recording was made with, from the text stored in its metadata."""
    md = meta.get("scenario", {})
    text, path = md.get("text"), md.get("path")
    if not text or not path:
        return None
    doc = tomllib.loads(text)
    for p in (Path(path), REPO / "scenarios" / Path(path).name):
        try:
            return scenario.loads(doc, p)
        except ConfigError:
            continue
    return None


def controller_from_metadata(
    meta: dict[str, dict[str, str]], scn: scenario.Scenario | None
) -> ctrlconfig.ControllerConfig:
    md = meta.get("controller_config", {})
    if md.get("text"):
        return ctrlconfig.loads(md["text"], md.get("path", "<recording>"))
    if scn is not None:
        return ctrlconfig.load(scn.controller)
    return ctrlconfig.loads("", "<defaults>")


def per_cycle_flags(
    frames: list[Frame], node_ids: list[int], n: int, lookback: int = 3, e2e: bool = False
) -> tuple[BoolArray, BoolArray, BoolArray]:
    """(stuck, fault, saturated) [n, 4] from feedback status bits and command flags, by sync counter.

    ``e2e``: the frames carry the CRC byte after the layout (protocol/e2e.py; not checked here)."""
    p = protocol()
    node_to_ch = {nd: i for i, nd in enumerate(node_ids)}
    stuck = np.zeros((n, N_CHANNELS), dtype=bool)
    fault = np.zeros((n, N_CHANNELS), dtype=bool)
    sat = np.zeros((n, N_CHANNELS), dtype=bool)
    fb_base, cmd_base = p.bases["feedback"], p.bases["command"]
    counters: list[int] = []
    for _t, cid, data, _tx in frames:
        if cid == p.sync.frame_id:
            if len(data) == 1:
                counters.append(data[0])
            continue
        if not counters:
            continue
        is_fb = len(data) == 7 + e2e and (cid - fb_base) in node_to_ch
        is_cmd = len(data) == 6 + e2e and (cid - cmd_base) in node_to_ch
        if not (is_fb or is_cmd):
            continue
        ctr = data[6] if is_fb else data[4]
        row = next(
            (
                i
                for i in range(len(counters) - 1, max(-1, len(counters) - 1 - lookback), -1)
                if counters[i] == ctr
            ),
            None,
        )
        if row is None or row >= n:
            continue
        if is_fb:
            ch = node_to_ch[cid - fb_base]
            status = data[4] | data[5] << 8
            stuck[row, ch] = bool(status & FB_STUCK)
            fault[row, ch] = bool(status & FB_FAULT)
        else:
            sat[row, node_to_ch[cid - cmd_base]] |= bool(data[5] & CMD_SATURATED)
    return stuck, fault, sat


def markers_of(scn: scenario.Scenario | None) -> list[Marker]:
    if scn is None:
        return []
    out = [
        Marker(e.t_s, None, e.channels, ", ".join(f"{k}={v:g}" for k, v in e.changes.items()))
        for e in scn.plant.events
    ]
    out += [Marker(f.t_s, f.t_s + f.duration_s, f.channels, f.kind) for f in scn.plant.faults]
    return out


def param_markers(frames: list[Frame], cfg: ctrlconfig.ControllerConfig) -> list[Marker]:
    """A marker at the first cycle of each accepted parameter change (rig.record.params)."""
    out = []
    for e in params.run_timeline(frames, cfg).entries:
        label = params.log_line(e).split(" ", 1)[1].rsplit(" at cycle", 1)[0]
        out.append(Marker((e["cycle"] - 1) * cfg.dt_s, None, params.entry_channels(e), label))
    return out


def sdo_markers(frames: list[Frame], node_ids: list[int], dt_s: float,
                scn: scenario.Scenario | None) -> list[Marker]:
    """The drives' plant changes over SDO the scenario does not schedule (a `rig load` mid-run;
    docs/live.md "Live loads"): one marker per channel and cycle, "sdo J=0.005"."""
    initial = scn.plant.channels if scn is not None else ()
    events = scn.plant.events if scn is not None else ()
    planned = {(round(e.t_s / dt_s) + 1, ch) for e in events for ch in e.channels}  # SYNC numbers
    by: dict[tuple[int, int], list[str]] = {}
    for e in params.load_timeline(frames, node_ids, dt_s, initial):
        ch = int(str(e["key"])[len("drive"):].split(".")[0])
        if (e["cycle"], ch) not in planned:
            by.setdefault((e["cycle"], ch), []).append(f"{str(e['key']).split('.')[1]}={e['new']:g}")
    return [Marker((cyc - 1) * dt_s, None, (ch,), "sdo " + ", ".join(v))
            for (cyc, ch), v in sorted(by.items())]


def score_references(
    data: CycleData,
    w_ref: FloatArray,
    a_ref: FloatArray,
    dt_s: float,
    cfg: ctrlconfig.ControllerConfig,
    bounds: Bounds,
    gated: tuple[int, ...] = (1, 2, 3, 4),
) -> list[ChannelResult]:
    """Scores against given reference arrays (an imported log without a scenario)."""
    out = []
    for c in range(N_CHANNELS):
        s, src = score_channel(data, c, w_ref[:, c], a_ref[:, c], dt_s, cfg.channels[c].counts_per_rev)
        g = (c + 1) in gated and bool(np.any(w_ref[:, c] != 0.0))
        out.append(ChannelResult(c + 1, s, src, g, bounds.violations(s) if g else [], None))
    return out


def _scored(scn: scenario.Scenario | None, cfg: ctrlconfig.ControllerConfig, data: CycleData,
            notes: list[str]) -> tuple[FloatArray, FloatArray, list[ChannelResult], CockpitResult | None]:
    """(w_ref, a_ref, channel scores, cockpit) of a run: against its scenario, else against the
    Reference frames of the log (a note says so)."""
    dt = cfg.dt_s
    if scn is not None:
        case = make_case(scn, cfg)
        return (scenario.reference_matrix(scn, dt), scenario.reference_accel_matrix(scn, dt),
                score_cycles(case, data), score_platform(case, data))
    w_ref = np.nan_to_num(data.w_ref_rad_s)
    a_ref = np.gradient(w_ref, dt, axis=0) if data.cycles > 1 else np.zeros_like(w_ref)
    notes.append("no scenario: references taken from the Reference frames of the log")
    return w_ref, a_ref, score_references(data, w_ref, a_ref, dt, cfg, Bounds()), None


def from_frames(
    frames: list[Frame],
    name: str,
    meta: dict[str, dict[str, str]] | None = None,
    scn: scenario.Scenario | None = None,
    source: str = "recording",
    run_dir: Path | None = None,
    notes: list[str] | None = None,
) -> RunData:
    """Everything the figures and tables need, from the bus frames of one run."""
    meta = meta or {}
    notes = list(notes or [])
    if scn is None:
        try:
            scn = scenario_from_metadata(meta)
        except (ConfigError, tomllib.TOMLDecodeError) as exc:
            notes.append(f"scenario in the metadata not usable: {exc}")
    cfg = controller_from_metadata(meta, scn)
    dt = cfg.dt_s
    node_ids = [ch.node_id for ch in cfg.channels]
    data = extract_cycles(frames, node_ids, e2e=bool(cfg.e2e))
    n = data.cycles
    if n == 0:
        where = run_dir if run_dir is not None else name
        raise RunFolderError(f"{where}: the recording holds no SYNC frame of the rig's protocol")
    stuck, fault, sat = per_cycle_flags(frames, node_ids, n, e2e=bool(cfg.e2e))
    fault |= data.fb_missing
    expected: int | None = None
    if "cycles" in meta.get("run", {}):
        expected = int(meta["run"]["cycles"])
    if scn is not None:
        expected = expected or scenario.n_cycles(scn, dt)
    w_ref, a_ref, channels, cockpit = _scored(scn, cfg, data, notes)
    w = np.array(data.w_true_rad_s, dtype=np.float64)
    a = np.array(data.a_true_rad_s2, dtype=np.float64)
    srcs = []
    for c in range(N_CHANNELS):
        if channels[c].source == "encoder":
            w[:, c] = metrics.encoder_velocity(data.counts[:, c], cfg.channels[c].counts_per_rev, dt)
            a[:, c] = metrics.differentiate(w[:, c], dt)
        srcs.append(channels[c].source)
    m = w_ref.shape[0]
    if m < n:  # the run went on past the profile: the reference is zero after its end
        w_ref = np.vstack([w_ref, np.zeros((n - m, N_CHANNELS))])
        a_ref = np.vstack([a_ref, np.zeros((n - m, N_CHANNELS))])
    rd = RunData(
        name=name,
        source=source,
        dt_s=dt,
        w=w,
        a=a,
        w_ref=w_ref[:n],
        a_ref=a_ref[:n],
        u_V=data.u_V,
        stuck=stuck,
        fault=fault,
        saturated=sat,
        v_limit=tuple(ch.v_limit_volt for ch in cfg.channels),
        channels=channels,
        response_src=tuple(srcs),
        cycles_expected=expected,
        markers=markers_of(scn) + param_markers(frames, cfg) + sdo_markers(frames, node_ids, dt, scn),
        metadata=meta,
        run_dir=run_dir,
        scn=scn,
        notes=notes,
        mode=meta.get("run", {}).get("mode", ""),
        cockpit=cockpit,
    )
    if rd.partial:
        rd.notes.append(f"partial recording: {n} of {expected} cycles")
    return rd


def load_run(run_dir: Path, scenario_path: Path | None = None) -> RunData:
    """RunData of a run folder (see the module doc). Bad input is a RunFolderError naming the file."""
    run_dir = Path(run_dir)
    frames, meta, source, notes = read_frames(run_dir)
    scn = scenario.load(scenario_path) if scenario_path is not None else None
    name = meta.get("run", {}).get("scenario") or (scn.name if scn else None) or run_dir.name
    if source == "recording.canlog" and not meta:
        notes.append("no readable MCAP metadata: recovered from recording.canlog alone")
    try:
        return from_frames(frames, name, meta, scn, source, run_dir, notes)
    except RigError:
        raise
    except (ValueError, KeyError) as exc:
        raise RunFolderError(f"{run_dir}: cannot interpret the recording: {exc}") from None


def from_sim(scn: scenario.Scenario, res: Any) -> RunData:
    """RunData of an in-process simulation (rig.sim.closedloop.SimResult) of a scenario."""
    cfg = ctrlconfig.load(scn.controller)
    dt = res.dt_s
    chans = []
    for c in range(N_CHANNELS):
        s = res.scores[c]
        gated = (c + 1) in scn.acceptance.channels
        memo = MEMO_RESULTS.get(scn.memo_case) if scn.memo_case else None
        chans.append(
            ChannelResult(
                c + 1, s, "truth", gated, scn.acceptance.bounds.violations(s) if gated else [], memo
            )
        )
    n = res.w.shape[0]
    fault = np.zeros((n, N_CHANNELS), dtype=bool)
    for f in scn.plant.faults:
        for k in range(n):
            if f.active(k * dt):
                for ch in f.channels:
                    fault[k, ch - 1] = True
    return RunData(
        name=scn.name,
        source="simulation",
        dt_s=dt,
        w=res.w,
        a=res.wdot,
        w_ref=res.w_ref,
        a_ref=res.wdot_ref,
        u_V=res.u_V,
        stuck=res.stuck,
        fault=fault,
        saturated=res.saturated,
        v_limit=tuple(ch.v_limit_volt for ch in cfg.channels),
        channels=chans,
        response_src=("truth",) * N_CHANNELS,
        cycles_expected=n,
        markers=markers_of(scn),
        scn=scn,
        mode="sim",
        cockpit=_sim_cockpit(scn, cfg, res.counts),
    )


def _sim_cockpit(scn: scenario.Scenario, cfg: ctrlconfig.ControllerConfig,
                 counts: Any) -> CockpitResult | None:
    """A simulated platform scenario's cockpit, from the simulation's encoder counts."""
    from rig.score.platform import score_cockpit

    plat = scn.platform
    if plat is None:
        return None
    cpr = cfg.channels[0].counts_per_rev
    return score_cockpit(plat.geometry, plat.cue, counts, cpr, cfg.dt_s, plat.bounds)


def finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None
