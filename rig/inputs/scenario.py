"""Declarative scenarios (TOML): profile per channel, controller config, plant, acceptance.

Format and semantics: docs/scenarios.md. The ``[plant]`` table is parsed by
plant_py.config.load_plant_doc (one parser for the rig and the plant process). Paths are
relative to the scenario file. Every error is a ConfigError naming the file and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from plant_py.config import PlantConfig, load_plant_doc, read_scenario_toml
from plant_py.errors import PlantError
from protocol import N_CHANNELS, RUN_MODES
from rig.errors import ConfigError
from rig.inputs import ctrlevents, profiles
from rig.inputs.acceptance import VELOCITY_CONVENTIONS, Acceptance, Bounds
from rig.inputs.busfaults import BusFaults, load_bus, scenario_text
from rig.inputs.ctrlevents import CtrlEvent
from rig.inputs.drive import DriveOptions, load_drive
from rig.inputs.e2e import load_e2e
from rig.inputs.memo import MEMO_RESULTS
from rig.inputs.platform import PlatformSpec, load_platform
from rig.inputs.profiles import Profile
from rig.inputs.reaction import load_reaction as reaction
from rig.inputs.realtime import RealtimeOptions, load_realtime

FloatArray = npt.NDArray[np.float64]
MODES = RUN_MODES
PROFILE_KINDS = ("wr1", "wr2", "wr1_v1", "wr2_v1", "csv", "zero")
TAIL_S = 1.0  # default duration = longest profile + this (lets the response settle)

_TOP_KEYS = ("name", "description", "mode", "duration_s", "controller", "memo_case", "profile", "plant",
             "acceptance", "realtime", "bus", "drive", "e2e", "platform")
_PROFILE_KEYS = ("kind", "scale", "delay_s", "file", "column")
_ACCEPT_KEYS = ("R_w_max", "R_wdot_max", "delay_max_s", "channels", "corrupted", "reaction", "platform",
                "velocity")


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    path: Path
    mode: str
    duration_s: float
    controller: Path
    memo_case: str | None
    profiles: tuple[Profile, ...]  # one per channel
    plant: PlantConfig
    acceptance: Acceptance
    realtime: RealtimeOptions | None = None  # the [realtime] table (rig.inputs.realtime); None: absent
    bus: BusFaults | None = None  # the [bus] table (rig.inputs.busfaults): run through the gateway
    drive: DriveOptions = DriveOptions()  # the [drive] table (rig.inputs.drive)
    e2e: bool = False  # the [e2e] table (rig.inputs.e2e): CRC on Command and Feedback
    platform: PlatformSpec | None = None  # the [platform] table (rig.inputs.platform): the jacks' cue
    controller_events: tuple[CtrlEvent, ...] = ()  # [[controller.events]] (rig.inputs.ctrlevents)
    # every file the load read besides the document itself (resolved, no repeats):
    # the controller config, profile CSVs, the platform file, a pose CSV. A sweep's fingerprint
    # hashes them (rig.sweep.spec); tests/unit/test_sweep.py checks that no read is missing.
    sources: tuple[Path, ...] = field(default=(), compare=False)


def _err(src: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{src}: {key}: {msg}")


def _num(v: Any, src: str, key: str, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _err(src, key, f"must be a number (got {v!r})")
    x = float(v)
    if not math.isfinite(x):
        raise _err(src, key, f"must be finite (got {v!r})")
    if positive and not x > 0.0:
        raise _err(src, key, f"must be > 0 (got {v!r})")
    if nonneg and x < 0.0:
        raise _err(src, key, f"must be >= 0 (got {v!r})")
    return x


def _str(v: Any, src: str, key: str) -> str:
    if not isinstance(v, str):
        raise _err(src, key, f"must be a string (got {v!r})")
    return v


def _unknown(d: dict[str, Any], allowed: tuple[str, ...], src: str, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            raise _err(src, f"{prefix}{k}", f"unknown key (allowed: {', '.join(allowed)})")


def _profile(spec: dict[str, Any], src: str, where: str, base_dir: Path, reads: list[Path]) -> Profile:
    kind = _str(spec.get("kind", "zero"), src, f"{where}.kind")
    if kind not in PROFILE_KINDS:
        raise _err(src, f"{where}.kind", f"must be one of {', '.join(PROFILE_KINDS)} (got {kind!r})")
    scale = _num(spec.get("scale", 1.0), src, f"{where}.scale")
    delay = _num(spec.get("delay_s", 0.0), src, f"{where}.delay_s", nonneg=True)
    if kind == "csv":
        if "file" not in spec:
            raise _err(src, f"{where}.file", "missing (needed for kind = \"csv\")")
        f = base_dir / _str(spec["file"], src, f"{where}.file")
        col = spec.get("column", 1)
        if isinstance(col, bool) or not isinstance(col, int) or col < 1:
            raise _err(src, f"{where}.column", f"must be an integer >= 1 (got {col!r})")
        if not f.is_file():
            raise _err(src, f"{where}.file", f"no such file: {f}")
        reads.append(f)
        base = profiles.from_csv(f, col)
    else:
        for k in ("file", "column"):
            if k in spec:
                raise _err(src, f"{where}.{k}", "only for kind = \"csv\"")
        base = profiles.by_kind(kind)
    return base.scaled(scale).delayed(delay)


def _channel_profiles(doc: dict[str, Any], src: str, base_dir: Path, reads: list[Path]) -> list[Profile]:
    prof = doc.get("profile", {})
    if not isinstance(prof, dict):
        raise _err(src, "profile", "must be a table")
    ch_tables = {f"ch{n}": n for n in range(1, N_CHANNELS + 1)}
    _unknown(prof, _PROFILE_KEYS + tuple(ch_tables), src, "profile.")
    default = {k: v for k, v in prof.items() if k not in ch_tables}
    chans: list[Profile] = []
    for n in range(1, N_CHANNELS + 1):
        over = prof.get(f"ch{n}", {})
        if not isinstance(over, dict):
            raise _err(src, f"profile.ch{n}", "must be a table")
        _unknown(over, _PROFILE_KEYS, src, f"profile.ch{n}.")
        # a per-channel kind replaces the default spec entirely except for unspecified scale/delay
        spec = dict(over) if "kind" in over else {**default, **over}
        if "kind" in over:
            for k in ("scale", "delay_s"):
                if k not in spec and k in default:
                    spec[k] = default[k]
        chans.append(_profile(spec, src, f"profile.ch{n}" if over else "profile", base_dir, reads))
    return chans


def loads(doc: dict[str, Any], path: Path) -> Scenario:
    """Build a Scenario from a decoded TOML document; ``path`` locates relative files and errors."""
    src = str(path)
    base_dir = path.parent
    _unknown(doc, _TOP_KEYS, src, "")
    name = _str(doc.get("name", path.stem), src, "name")
    description = _str(doc.get("description", ""), src, "description")
    mode = _str(doc.get("mode", "lockstep"), src, "mode")
    if mode not in MODES:
        raise _err(src, "mode", f"must be one of {', '.join(MODES)} (got {mode!r})")
    if "controller" not in doc:
        raise _err(src, "controller", "missing (path of the controller INI, relative to the scenario)")
    ctl_doc = doc["controller"]
    events: tuple[CtrlEvent, ...] = ()
    if isinstance(ctl_doc, dict):  # [controller] config = "...", [[controller.events]] (docs/live.md)
        _unknown(ctl_doc, ("config", "events"), src, "controller.")
        if "config" not in ctl_doc:
            raise _err(src, "controller.config",
                       "missing (path of the controller INI, relative to the scenario)")
        events = ctrlevents.parse(ctl_doc.get("events", []), src)
        ctl_doc = ctl_doc["config"]
    controller = (base_dir / _str(ctl_doc, src, "controller")).resolve()
    if not controller.is_file():
        raise _err(src, "controller", f"no such file: {controller}")
    memo_case = doc.get("memo_case")
    if memo_case is not None:
        memo_case = _str(memo_case, src, "memo_case")
        if memo_case not in MEMO_RESULTS:
            raise _err(src, "memo_case", f"unknown case {memo_case!r} (known: {', '.join(MEMO_RESULTS)})")

    reads = [controller]  # the drive and e2e checks read it
    plat = load_platform(doc, src, base_dir)
    if plat is not None:
        reads += [plat.file, *([plat.pose_csv] if plat.pose_csv is not None else [])]
    refs = plat.references() if plat is not None else None  # one, shared: it caches the four jacks
    chans = (_channel_profiles(doc, src, base_dir, reads) if refs is None
             else [refs.channel(i) for i in range(N_CHANNELS)])

    try:
        plant = load_plant_doc(doc, src, base_dir)  # with [platform]: its channels (plant_py.platform)
    except PlantError as exc:
        raise ConfigError(str(exc)) from None

    if "duration_s" in doc:
        duration = _num(doc["duration_s"], src, "duration_s", positive=True)
    else:
        duration = max(p.duration_s for p in chans) + TAIL_S

    return Scenario(name=name, description=description, path=path, mode=mode, duration_s=duration,
                    controller=controller, memo_case=memo_case, profiles=tuple(chans), plant=plant,
                    acceptance=_acceptance(doc, src),
                    realtime=load_realtime(doc.get("realtime"), src),
                    bus=load_bus(doc.get("bus"), src, scenario_text(path) if "bus" in doc else ""),
                    drive=load_drive(doc.get("drive"), src, controller), e2e=load_e2e(doc, src, controller),
                    platform=plat, controller_events=events, sources=_unique(reads))


def _unique(paths: list[Path]) -> tuple[Path, ...]:
    return tuple(dict.fromkeys(p.resolve() for p in paths))


def _acceptance(doc: dict[str, Any], src: str) -> Acceptance:
    """The [acceptance] table: bounds ("off" = not gated), gated channels, corrupted-cycle policy,
    fault reaction and the velocity convention of the scores (docs/scoring.md)."""
    acc = doc.get("acceptance", {})
    if not isinstance(acc, dict):
        raise _err(src, "acceptance", "must be a table")
    _unknown(acc, _ACCEPT_KEYS, src, "acceptance.")
    d = Bounds()

    def bound(key: str, default: float | None, **kw: bool) -> float | None:
        # "off": scored and reported, not gated (the report says so); anything else is a number.
        v = acc.get(key, default)
        return None if v == "off" else _num(v, src, f"acceptance.{key}", **kw)

    bounds = Bounds(R_w_max=bound("R_w_max", d.R_w_max, positive=True),
                    R_wdot_max=bound("R_wdot_max", d.R_wdot_max, positive=True),
                    delay_max_s=bound("delay_max_s", d.delay_max_s, nonneg=True))
    gated = acc.get("channels", list(range(1, N_CHANNELS + 1)))
    if not isinstance(gated, list) or any(isinstance(c, bool) or not isinstance(c, int) or
                                          not 1 <= c <= N_CHANNELS for c in gated):
        raise _err(src, "acceptance.channels",
                   f"must be a list of channel numbers 1..{N_CHANNELS} (got {gated!r})")
    corrupted = acc.get("corrupted", "fail")
    if corrupted not in ("fail", "exclude"):
        raise _err(src, "acceptance.corrupted", f"must be \"fail\" or \"exclude\" (got {corrupted!r})")
    velocity = acc.get("velocity", Acceptance().velocity)
    if velocity not in VELOCITY_CONVENTIONS:
        raise _err(src, "acceptance.velocity",
                   f"must be one of {', '.join(repr(v) for v in VELOCITY_CONVENTIONS)} (got {velocity!r})")
    return Acceptance(bounds, tuple(sorted(set(gated))), corrupted, reaction(doc, src), velocity)


def load(path: str | Path) -> Scenario:
    p = Path(path)
    try:
        doc = read_scenario_toml(p)
    except PlantError as exc:
        raise ConfigError(str(exc)) from None
    return loads(doc, p)


def n_cycles(scn: Scenario, dt_s: float) -> int:
    return int(round(scn.duration_s / dt_s))


def reference_matrix(scn: Scenario, dt_s: float) -> FloatArray:
    """[N, 4] velocity references at t_k = k dt, k = 0..N-1 (row k = SYNC counter k + 1)."""
    t = profiles.grid(scn.duration_s, dt_s)
    return np.stack([p.sample(t) for p in scn.profiles], axis=1)


def reference_accel_matrix(scn: Scenario, dt_s: float) -> FloatArray:
    """[N, 4] acceleration references on the same grid (analytic for wr1/wr2)."""
    t = profiles.grid(scn.duration_s, dt_s)
    return np.stack([p.accel(t) for p in scn.profiles], axis=1)
