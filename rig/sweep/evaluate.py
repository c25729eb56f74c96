"""One chunk of sweep cases -> one result row per case (runs in the workers).

A case = the base scenario with overrides applied: plant fields (validated by ChannelParams),
controller keys (validated by the controller config parser through ctrlconfig.dumps/loads, so an
emitted case is exactly what ran), profile kind/scale/delay (through rig.inputs.scenario.loads). Cases
whose base has no plant events or faults and uses the exact integrator run in the C batch kernel
(rig.sweep.kernel; a [platform] base with the platform's loads at every step, plant_c/platload.c, its
platform keys rebuilding the scenario), the others through rig.sim.closedloop.simulate_core; both give
the numbers of the one-case path (a platform case: equal within the C and Python load terms' rounding,
tests/unit/test_sweep_platform_c.py). A case that cannot be built or raises is a row with status "failed"
and its reason.
"""

from __future__ import annotations

import copy
import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from plant_py.config import read_scenario_toml
from plant_py.errors import PlantError
from plant_py.model import ChannelParams
from plant_py.platform import Geometry
from rig.errors import RigError
from rig.inputs import ctrlconfig, scenario
from rig.inputs.acceptance import Bounds
from rig.inputs.ctrlconfig import ControllerConfig
from rig.score.metrics import DEFAULT_VELOCITY, Score, scored_reference_accel, scored_signals
from rig.sim import closedloop
from rig.sweep import kernel
from rig.sweep.scoring import score_many
from rig.sweep.spec import N_CHANNELS

FloatArray = npt.NDArray[np.float64]
SCORE_COLS = ("R_w", "R_wdot", "delay_s")
RESULT_COLS = ("status", "pass", "severity", "R_w", "R_wdot", "delay_s", "sat_frac", "stuck_s",
               *(f"ch{c}_{m}" for c in range(1, N_CHANNELS + 1) for m in SCORE_COLS), "reason")


@dataclass(frozen=True)
class Plan:
    """What a worker needs besides the cases: picklable, small."""

    base: str  # base scenario path
    sweep_dir: str  # relative controller files in overrides are relative to this
    keys: tuple[str, ...]
    fingerprint: str


@dataclass
class _Base:
    doc: dict[str, Any]
    scn: scenario.Scenario
    ctrl: ControllerConfig
    fast: bool  # no events/faults, exact integrator: the C batch kernel applies (with a platform too)


@cache
def _base(path: str, fingerprint: str) -> _Base:
    del fingerprint  # cache key only: a changed file is a new plan
    doc = read_scenario_toml(path)
    scn = scenario.loads(doc, Path(path))
    ctrl = ctrlconfig.load(scn.controller)
    pc = scn.plant
    return _Base(doc, scn, ctrl, not pc.events and not pc.faults and pc.integrator == "exact")


def base_of(plan: Plan) -> _Base:
    """The plan's base scenario, as the workers load it (cached)."""
    return _base(plan.base, plan.fingerprint)


class _LRU(OrderedDict[Any, Any]):
    def __init__(self, size: int) -> None:
        super().__init__()
        self.size = size

    def put(self, k: Any, v: Any) -> Any:
        self[k] = v
        if len(self) > self.size:
            self.popitem(last=False)
        return v


_PROFILES = _LRU(256)
_CTRLS = _LRU(1024)
_PLATFORMS = _LRU(64)


def _split(key: str) -> tuple[str, int | None, str]:
    parts = key.split(".")
    if len(parts) == 1:
        return parts[0], None, "file"
    if len(parts) == 3:
        return parts[0], int(parts[1][2:]), parts[2]
    return parts[0], None, parts[1]


def apply_profile(doc: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """A copy of the scenario document with profile overrides applied (also used by emit)."""
    d = copy.deepcopy(doc)
    prof = d.setdefault("profile", {})
    for key, v in over.items():
        _, ch, name = _split(key)
        if ch is None:
            prof[name] = v
            for n in range(1, N_CHANNELS + 1):  # a default applies to channels that do not set it
                sub = prof.get(f"ch{n}")
                if isinstance(sub, dict) and name in sub:
                    sub[name] = v
        else:
            prof.setdefault(f"ch{ch}", {})[name] = v
    if any(_split(k)[2] == "kind" for k in over):
        for n in range(1, N_CHANNELS + 1):  # kind != csv: drop csv-only keys
            for t in (prof, prof.get(f"ch{n}", {})):
                if t.get("kind") != "csv":
                    t.pop("file", None)
                    t.pop("column", None)
    return d


def _profile(b: _Base, base_path: str, fingerprint: str, over: dict[str, Any],
             dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The references sampled at the case's own dt (a swept controller file may set another)."""
    # keyed by the base too: a long-lived worker (Dask) or one process runs cases of several sweeps
    key = (base_path, fingerprint, dt, tuple(sorted(over.items())))
    hit = _PROFILES.get(key)
    if hit is not None:
        return hit
    scn = scenario.loads(apply_profile(b.doc, over), Path(base_path)) if over else b.scn
    ref = scenario.reference_matrix(scn, dt)
    refd = scenario.reference_accel_matrix(scn, dt)
    ref_in = np.vectorize(closedloop.wire_reference, otypes=[np.float64])(ref)
    return _PROFILES.put(key, (ref, refd, ref_in))


def apply_platform(doc: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """A copy of the scenario document with platform overrides: a platform file key goes into the
    [platform] table (which overrides the file); cue_scale multiplies every cue's fraction (also used
    by emit)."""
    d = copy.deepcopy(doc)
    t = d["platform"]
    for key, v in over.items():
        name = key.split(".", 1)[1]
        if name == "cue_scale":
            for c in t.get("cue", []):
                c["fraction"] = float(c.get("fraction", 0.75)) * float(v)
        else:
            t[name] = v
    return d


def platform_case(b: _Base, base_path: str, fingerprint: str, over: dict[str, Any], dt_s: float | None = None
                  ) -> tuple[scenario.Scenario, tuple[FloatArray, FloatArray, FloatArray]]:
    """The scenario of a [platform] base with platform overrides, and its references sampled at
    ``dt_s`` (default: the base controller's; cached, keyed by the base too, as _profile)."""
    dt = b.ctrl.dt_s if dt_s is None else dt_s
    if not over:
        return b.scn, _profile(b, base_path, fingerprint, {}, dt)
    key = (base_path, fingerprint, dt, tuple(sorted(over.items())))
    hit = _PLATFORMS.get(key)
    if hit is not None:
        return hit
    scn = scenario.loads(apply_platform(b.doc, over), Path(base_path))
    ref = scenario.reference_matrix(scn, dt)
    refd = scenario.reference_accel_matrix(scn, dt)
    ref_in = np.vectorize(closedloop.wire_reference, otypes=[np.float64])(ref)
    return _PLATFORMS.put(key, (scn, (ref, refd, ref_in)))


def controller_for(base_ctrl: ControllerConfig, sweep_dir: str, over: dict[str, Any],
                   fingerprint: str) -> ControllerConfig:
    """Base config (or the swept controller file) with key overrides, validated by the INI parser."""
    # the base and the fingerprint too, as in _profile: an edited swept file is a new key
    key = (base_ctrl, sweep_dir, fingerprint, tuple(sorted(over.items())))
    hit = _CTRLS.get(key)
    if hit is not None:
        return hit
    cfg = base_ctrl
    if "controller" in over:
        cfg = ctrlconfig.load(Path(sweep_dir) / str(over["controller"]))
    chans = list(cfg.channels)
    for k, v in sorted(over.items(), key=lambda kv: (kv[0].count("."), kv[0])):  # all-channel keys first
        if k == "controller":
            continue
        _, ch, name = _split(k)
        for c in ([ch - 1] if ch else range(N_CHANNELS)):
            cc = chans[c]
            if name[0] in "ab" and name[1:].isdigit():
                t = list(getattr(cc, name[0]))
                t[int(name[1]) - 1] = float(v)
                abc = (t[0], t[1], t[2])
                chans[c] = replace(cc, a=abc) if name[0] == "a" else replace(cc, b=abc)
            elif name == "nl_enable":
                chans[c] = replace(cc, nl_enable=bool(v))
            else:
                chans[c] = replace(cc, **{name: v})
    cfg = replace(cfg, channels=tuple(chans))
    if over:
        cfg = ctrlconfig.loads(ctrlconfig.dumps(cfg), "controller")  # the parser's own range checks
    return _CTRLS.put(key, cfg)


def plant_for(base: Sequence[ChannelParams], over: dict[str, Any]) -> tuple[ChannelParams, ...]:
    """Base channels with plant overrides (all-channel keys first), each validated."""
    common = {}
    per: dict[int, dict[str, Any]] = {}
    for k, v in over.items():
        _, ch, name = _split(k)
        if ch is None:
            common[name] = v
        else:
            per.setdefault(ch - 1, {})[name] = v
    done: dict[ChannelParams, ChannelParams] = {}  # equal base channels are built and checked once
    chans = []
    for c, p0 in enumerate(base):
        if c in per:
            p = replace(p0, **{**common, **per[c]})
        elif p0 in done:
            chans.append(done[p0])
            continue
        else:
            p = replace(p0, **common) if common else p0
        try:
            p.validate()
        except PlantError as exc:
            raise PlantError(f"plant.ch{c + 1}.{exc}", field=exc.field) from None
        if c not in per:
            done[p0] = p
        chans.append(p)
    return tuple(chans)


def _groups(over: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """(plant, controller, profile) overrides; the platform's: platform_over."""
    g: dict[str, dict[str, Any]] = {"plant": {}, "controller": {}, "profile": {}, "platform": {}}
    for k, v in over.items():
        g[k.split(".")[0]][k] = v
    return g["plant"], g["controller"], g["profile"]


def platform_over(over: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in over.items() if k.startswith("platform.")}


def severity(scores: Sequence[Score], bounds: Bounds, channels: Sequence[int]) -> float:
    """max over gated channels and bounds of value / bound (> 1 fails; inf: nan or shift limit)."""
    worst = 0.0
    for c in channels:
        s = scores[c - 1]
        if s.at_limit:
            return math.inf
        for v, lim in ((s.R_w, bounds.R_w_max), (s.R_wdot, bounds.R_wdot_max), (s.delay_s,
                                                                                bounds.delay_max_s)):
            if lim is None:
                continue
            if not math.isfinite(v):
                return math.inf
            worst = max(worst, v / lim if lim > 0 else (math.inf if v > 0 else 0.0))
    return worst


def _row(idx: int, over: dict[str, Any], keys: Sequence[str], b: _Base, scores: Sequence[Score] | None,
         sat: np.ndarray | None, stuck: np.ndarray | None, dt: float, reason: str = "") -> dict[str, Any]:
    row: dict[str, Any] = {"case": idx, **{k: over.get(k) for k in keys}}
    acc = b.scn.acceptance
    gated = acc.channels or tuple(range(1, N_CHANNELS + 1))
    if scores is None or sat is None or stuck is None:
        row.update({"status": "failed", "pass": False, "severity": math.inf, "reason": reason,
                    "R_w": math.nan, "R_wdot": math.nan, "delay_s": math.nan, "sat_frac": math.nan,
                    "stuck_s": math.nan})
        for c in range(1, N_CHANNELS + 1):
            for m in SCORE_COLS:
                row[f"ch{c}_{m}"] = math.nan
        return row
    ok = all(acc.bounds.passes(scores[c - 1]) for c in acc.channels)
    row.update({"status": "ok", "pass": ok, "severity": severity(scores, acc.bounds, gated),
                "R_w": max(scores[c - 1].R_w for c in gated),
                "R_wdot": max(scores[c - 1].R_wdot for c in gated),
                "delay_s": max(scores[c - 1].delay_s for c in gated),
                "sat_frac": float(sat.mean()) if sat.size else 0.0,
                "stuck_s": float(stuck.sum(axis=0).max()) * dt if stuck.size else 0.0, "reason": reason})
    for c in range(1, N_CHANNELS + 1):
        s = scores[c - 1]
        row[f"ch{c}_R_w"], row[f"ch{c}_R_wdot"], row[f"ch{c}_delay_s"] = s.R_w, s.R_wdot, s.delay_s
    return row


def score_channels(chans: Sequence[tuple[FloatArray, FloatArray, FloatArray, FloatArray]], dt: float,
                   batch: int = 128, velocity: str = DEFAULT_VELOCITY) -> list[Score]:
    """metrics.score of each (w, wdot, ref, refd) channel (truth w, wdot, scored by the ``velocity``
    convention), in batches of equal length; a channel whose four arrays equal an earlier one's
    (common: identical channels) reuses its Score."""
    key_of: dict[tuple[int, bytes], int] = {}
    uniq: list[int] = []
    src: list[int] = []
    for j, (w, wd, r, rd) in enumerate(chans):
        k = (w.shape[0], w.tobytes() + wd.tobytes() + r.tobytes() + rd.tobytes())
        if k not in key_of:
            key_of[k] = j
            uniq.append(j)
        src.append(key_of[k])
    by_n: dict[int, list[int]] = {}
    for j in uniq:
        by_n.setdefault(chans[j][0].shape[0], []).append(j)
    out: dict[int, Score] = {}
    for js in by_n.values():
        for s0 in range(0, len(js), batch):
            part = js[s0:s0 + batch]
            w, wd, r, rd = (np.stack([chans[j][q] for j in part]) for q in range(4))
            w, wd = scored_signals(w, wd, dt, velocity)
            rd = scored_reference_accel(r, rd, dt, velocity)
            out.update(zip(part, score_many(w, r, wd, rd, dt), strict=True))
    return [out[j] for j in src]


def evaluate_chunk(plan: Plan, items: Sequence[tuple[int, dict[str, Any]]]) -> list[dict[str, Any]]:
    """Rows for the cases ``items`` ((index, overrides) pairs), in the same order."""
    b = _base(plan.base, plan.fingerprint)
    rows: dict[int, dict[str, Any]] = {}
    fast: list[tuple[int, dict[str, Any], ControllerConfig, tuple[ChannelParams, ...], Any,
                     Geometry | None]] = []
    for idx, over in items:
        try:
            p_over, c_over, r_over = _groups(over)
            ctrl = controller_for(b.ctrl, plan.sweep_dir, c_over, plan.fingerprint)
            scn = b.scn
            if scn.platform is not None:  # its cue, and its loads at every step (C kernel or Python)
                scn, refs = platform_case(b, plan.base, plan.fingerprint, platform_over(over), ctrl.dt_s)
            else:
                refs = _profile(b, plan.base, plan.fingerprint, r_over, ctrl.dt_s)
            params = plant_for(scn.plant.channels, p_over)
            if b.fast:
                fast.append((idx, over, ctrl, params, refs, scn.plant.platform))
                continue
            res = closedloop.simulate_core(ctrl, params, refs[0], refs[1], events=scn.plant.events,
                                           faults=scn.plant.faults, integrator=scn.plant.integrator,
                                           velocity=scn.acceptance.velocity, platform=scn.plant.platform)
            rows[idx] = _row(idx, over, plan.keys, b, res.scores, res.saturated, res.stuck, ctrl.dt_s)
        except (RigError, PlantError, ValueError, ArithmeticError) as exc:
            rows[idx] = _row(idx, over, plan.keys, b, None, None, None, 0.0, f"{type(exc).__name__}: {exc}")
    by_dt: dict[tuple[float, bool], list[int]] = {}
    for j, f in enumerate(fast):
        by_dt.setdefault((f[2].dt_s, f[5] is not None), []).append(j)
    for (dt, plat), js in by_dt.items():
        sel = [fast[j] for j in js]
        geos = [f[5] for f in sel if f[5] is not None] if plat else None
        br = kernel.run_batch([f[2].channels for f in sel], [f[3] for f in sel], [f[4][2] for f in sel], dt,
                              platforms=geos)
        ran = [j for j in range(len(sel)) if br.status[j] == 0]
        pos = {j: q for q, j in enumerate(ran)}
        chans = []
        for j in ran:
            n = int(br.n_cycles[j])
            refs = sel[j][4]
            chans += [(br.w[j, :n, c], br.wdot[j, :n, c], refs[0][:, c], refs[1][:, c])
                      for c in range(N_CHANNELS)]
        scores = score_channels(chans, dt, velocity=b.scn.acceptance.velocity)
        for j, (idx, over, _c, _p, _r, _g) in enumerate(sel):
            if br.status[j] == kernel.ERR_LOAD:  # as Plant._apply_load's PlantError
                rows[idx] = _row(idx, over, plan.keys, b, None, None, None, 0.0,
                                 "PlantError: load term: a channel's J, ks or load left its range")
                continue
            if br.status[j] != 0:
                why = kernel.LAW_ERRORS.get(int(br.status[j]), str(br.status[j]))
                reason = f"C law rejected the channel config: {why}"
                rows[idx] = _row(idx, over, plan.keys, b, None, None, None, 0.0, f"ConfigError: {reason}")
                continue
            q = pos[j] * N_CHANNELS
            n = int(br.n_cycles[j])
            rows[idx] = _row(idx, over, plan.keys, b, scores[q:q + N_CHANNELS], br.sat[j, :n],
                             br.stuck[j, :n], dt)
    return [rows[idx] for idx, _ in items]
