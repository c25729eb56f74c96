"""Sweep files (TOML): a base scenario, grid axes and Monte Carlo draws over plant, controller and
profile parameters. Format: docs/sweeps.md. Every error is a ConfigError naming file and key,
raised before any case runs.

The case list is a pure function of the file (and the files it names): case i is grid point
i // samples (C order over the axes as declared) with draw i of every [[random]] parameter, all
draws generated up front from ``seed``. Workers receive explicit (index, overrides) pairs.
"""

from __future__ import annotations

import hashlib
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plant_py.model import PARAM_FIELDS
from plant_py.platform import PLATFORM_PARAMS
from rig.errors import ConfigError
from rig.inputs import scenario

N_CHANNELS = 4
MAX_CASES = 10_000_000
PLANT_INT = ("counts_per_rev",)
CTRL_KEYS = ("kp", "ki", "a1", "a2", "a3", "b1", "b2", "b3", "nl_enable", "nl_c", "nl_alpha", "nl_beta",
             "v_limit_volt", "counts_per_rev")
CTRL_INT = ("nl_enable", "counts_per_rev")
PROFILE_KEYS = ("kind", "scale", "delay_s")
PROFILE_KINDS = ("wr1", "wr2", "wr1_v1", "wr2_v1", "zero")
# a [platform] base's keys: the platform file's numbers, and cue_scale (every cue's fraction times it)
PLATFORM_KEYS = ("mass_kg", "cue_scale", "k_heave_N_m", "k_roll_Nm_rad", "k_pitch_Nm_rad", "k_yaw_Nm_rad")
DISTS = {"uniform": ("lo", "hi"), "loguniform": ("lo", "hi"), "normal": ("mean", "sd"), "choice": ("values",)}
ALIASES = {"J": "plant.J_kgm2", "ks": "plant.ks_Nm_rad", "kt_ra": "plant.kt_ra_Nm_V", "f": "plant.f_Nms_rad",
           "Ts": "plant.Ts_Nm", "T_S": "plant.Ts_Nm", "Tr": "plant.Tr_Nm", "T_R": "plant.Tr_Nm",
           "load": "plant.load_Nm", "scale": "profile.scale", "delay": "profile.delay_s",
           "delay_s": "profile.delay_s", "kind": "profile.kind", "mass": "platform.mass_kg",
           "cue_scale": "platform.cue_scale",
           **{k: f"controller.{k}" for k in CTRL_KEYS}}
METRICS = ("R_w", "R_wdot", "delay_s", "severity", "sat_frac", "stuck_s", "pass")

_TOP = ("name", "description", "base", "samples", "seed", "chunk", "axis", "random", "plot")
_AXIS = ("key", "values", "lo", "hi", "n", "log")
_PLOT = ("x", "y", "metrics", "facet", "region", "log_x", "log_y", "stability")
_REGION = ("x", "y", "label")


def _err(src: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{src}: {key}: {msg}")


@dataclass(frozen=True)
class Param:
    """A sweepable parameter: canonical key, its group and its value type."""

    key: str  # canonical: plant[.chN].FIELD | controller[.chN].KEY | controller | profile[.chN].KEY
    group: str  # plant | controller | profile | platform
    channel: int | None  # None = every channel
    name: str  # the field / key (or "file" for the controller file)
    kind: str  # "float" | "int" | "str"


def resolve_key(raw: Any, src: str, where: str) -> Param:
    """Canonical parameter for a key as written (aliases: J, ks, Ts, T_S, kp, scale, ...)."""
    if not isinstance(raw, str) or not raw:
        raise _err(src, where, f"must be a parameter name (got {raw!r})")
    key = ALIASES.get(raw, raw)
    parts = key.split(".")
    group = parts[0]
    channel: int | None = None
    if len(parts) == 3 and parts[1].startswith("ch") and parts[1][2:].isdigit():
        channel = int(parts[1][2:])
        if not 1 <= channel <= N_CHANNELS:
            raise _err(src, where, f"{raw!r}: channel must be ch1..ch{N_CHANNELS}")
        parts = [parts[0], parts[2]]
    if group == "controller" and len(parts) == 1:
        return Param("controller", "controller", None, "file", "str")
    if len(parts) == 2:
        name = parts[1]
        prefix = f"{group}.ch{channel}." if channel else f"{group}."
        if group == "plant" and name in PARAM_FIELDS:
            return Param(prefix + name, group, channel, name, "int" if name in PLANT_INT else "float")
        if group == "controller" and name in CTRL_KEYS:
            return Param(prefix + name, group, channel, name, "int" if name in CTRL_INT else "float")
        if group == "profile" and name in PROFILE_KEYS:
            return Param(prefix + name, group, channel, name, "str" if name == "kind" else "float")
        if group == "platform" and name in PLATFORM_KEYS and channel is None:
            return Param(prefix + name, group, None, name, "float")
    raise _err(src, where,
               f"unknown parameter {raw!r} (plant.FIELD with FIELD one of {', '.join(PARAM_FIELDS)}; "
               f"controller.KEY with KEY one of {', '.join(CTRL_KEYS)}; controller (INI file); "
               f"profile.KEY with KEY one of {', '.join(PROFILE_KEYS)}; "
               f"platform.KEY with KEY one of {', '.join(PLATFORM_KEYS)} ([platform] bases); "
               "plant.chN.FIELD etc. for one channel; "
               f"aliases {', '.join(ALIASES)})")


def _check_value(p: Param, v: Any, src: str, where: str) -> Any:
    if p.kind == "str":
        if not isinstance(v, str):
            raise _err(src, where, f"{p.key} takes strings (got {v!r})")
        if p.name == "kind" and v not in PROFILE_KINDS:
            raise _err(src, where, f"profile kind must be one of {', '.join(PROFILE_KINDS)} (got {v!r})")
        return v
    if p.kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise _err(src, where, f"{p.key} takes integers (got {v!r})")
        return v
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _err(src, where, f"{p.key} takes finite numbers (got {v!r})")
    return float(v)


def _num(d: dict[str, Any], k: str, src: str, where: str) -> float:
    if k not in d:
        raise _err(src, f"{where}.{k}", "missing")
    v = d[k]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _err(src, f"{where}.{k}", f"must be a finite number (got {v!r})")
    return float(v)


def _unknown(d: dict[str, Any], allowed: tuple[str, ...], src: str, where: str) -> None:
    for k in d:
        if k not in allowed:
            raise _err(src, f"{where}{k}", f"unknown key (allowed: {', '.join(allowed)})")


@dataclass(frozen=True)
class Axis:
    param: Param
    values: tuple[Any, ...]
    log: bool = False


@dataclass(frozen=True)
class Random:
    param: Param
    dist: str
    args: tuple[Any, ...]  # (lo, hi) | (mean, sd) | (values...)


@dataclass(frozen=True)
class Region:
    x: tuple[float, float]
    y: tuple[float, float]
    label: str


@dataclass(frozen=True)
class PlotSpec:
    x: str  # canonical keys
    y: str
    metrics: tuple[str, ...] = ("R_w", "R_wdot", "delay_s")
    facet: str | None = None
    regions: tuple[Region, ...] = ()
    log_x: bool = False
    log_y: bool = False
    stability: bool = False  # overlay rig analyze's linear stability / gain-margin map (x = J, y = ks)


@dataclass(frozen=True)
class Sweep:
    path: Path
    name: str
    description: str
    base: Path
    axes: tuple[Axis, ...]
    randoms: tuple[Random, ...]
    samples: int
    seed: int
    chunk: int
    plot: PlotSpec | None
    fingerprint: str  # of ``inputs``: --resume refuses an out folder of another fingerprint
    sources: tuple[Path, ...] = ()  # every file a case reads (resolved): the sweep, the base and its reads
    inputs: tuple[tuple[str, str], ...] = ()  # (name relative to the sweep's folder, digest) of each source
    draws: dict[str, np.ndarray] = field(default_factory=dict, compare=False, repr=False)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(a.param.key for a in self.axes) + tuple(r.param.key for r in self.randoms)

    @property
    def params(self) -> tuple[Param, ...]:
        return tuple(a.param for a in self.axes) + tuple(r.param for r in self.randoms)

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.axes)

    @property
    def n_cases(self) -> int:
        return math.prod(self.grid_shape) * self.samples

    def case(self, i: int) -> dict[str, Any]:
        """Overrides of case i (canonical key -> value)."""
        if not 0 <= i < self.n_cases:
            raise ConfigError(f"{self.path}: case {i} outside 0..{self.n_cases - 1}")
        out: dict[str, Any] = {}
        if self.axes:
            idx = np.unravel_index(i // self.samples, self.grid_shape)
            for a, j in zip(self.axes, idx, strict=True):
                out[a.param.key] = a.values[int(j)]
        for r in self.randoms:
            x = self.draws[r.param.key][i]
            out[r.param.key] = r.args[int(x)] if r.dist == "choice" else float(x)
        return out

    def cases(self, indices: list[int] | range) -> list[tuple[int, dict[str, Any]]]:
        return [(i, self.case(i)) for i in indices]


def _axis(d: Any, src: str, where: str) -> Axis:
    if not isinstance(d, dict):
        raise _err(src, where, "must be a table")
    _unknown(d, _AXIS, src, f"{where}.")
    p = resolve_key(d.get("key"), src, f"{where}.key")
    log = d.get("log", False)
    if not isinstance(log, bool):
        raise _err(src, f"{where}.log", f"must be true or false (got {log!r})")
    if "values" in d:
        for k in ("lo", "hi", "n"):
            if k in d:
                raise _err(src, f"{where}.{k}", "give either values or lo/hi/n")
        vals = d["values"]
        if not isinstance(vals, list) or not vals:
            raise _err(src, f"{where}.values", "empty range: must be a non-empty list")
        values = tuple(_check_value(p, v, src, f"{where}.values[{j}]") for j, v in enumerate(vals, 1))
        if len(set(values)) != len(values):
            raise _err(src, f"{where}.values", "repeated value")
        return Axis(p, values, log)
    if p.kind != "float":
        raise _err(src, f"{where}.values", f"{p.key} takes a list of values (lo/hi/n is for numbers)")
    lo = _num(d, "lo", src, where)
    hi = _num(d, "hi", src, where)
    n = d.get("n")
    if isinstance(n, bool) or not isinstance(n, int):
        raise _err(src, f"{where}.n", f"must be an integer (got {n!r})")
    if n < 1:
        raise _err(src, f"{where}.n", f"empty range: n must be >= 1 (got {n})")
    if hi < lo:
        raise _err(src, f"{where}.hi", f"empty range: hi ({hi!r}) < lo ({lo!r})")
    if n > 1 and hi == lo:
        raise _err(src, f"{where}.hi", f"empty range: lo = hi with n = {n}")
    if log and lo <= 0.0:
        raise _err(src, f"{where}.lo", f"a log axis needs lo > 0 (got {lo!r})")
    arr = (np.geomspace(lo, hi, n) if log else np.linspace(lo, hi, n)) if n > 1 else np.array([lo])
    return Axis(p, tuple(float(x) for x in arr), log)


def _random(d: Any, src: str, where: str) -> Random:
    if not isinstance(d, dict):
        raise _err(src, where, "must be a table")
    p = resolve_key(d.get("key"), src, f"{where}.key")
    dist = d.get("dist")
    if dist not in DISTS:
        raise _err(src, f"{where}.dist", f"bad distribution {dist!r} (one of {', '.join(DISTS)})")
    _unknown(d, ("key", "dist") + DISTS[dist], src, f"{where}.")
    if dist == "choice":
        vals = d.get("values")
        if not isinstance(vals, list) or not vals:
            raise _err(src, f"{where}.values", "bad distribution: choice needs a non-empty list")
        return Random(p, dist, tuple(_check_value(p, v, src, f"{where}.values[{j}]") for j,
                                     v in enumerate(vals, 1)))
    if p.kind != "float":
        raise _err(src, f"{where}.dist", f"bad distribution: {p.key} takes only dist = \"choice\"")
    a, b = (_num(d, k, src, where) for k in DISTS[dist])
    if dist in ("uniform", "loguniform") and not a < b:
        raise _err(src, f"{where}.hi", f"bad distribution: needs lo < hi (got {a!r}, {b!r})")
    if dist == "loguniform" and a <= 0.0:
        raise _err(src, f"{where}.lo", f"bad distribution: loguniform needs lo > 0 (got {a!r})")
    if dist == "normal" and not b > 0.0:
        raise _err(src, f"{where}.sd", f"bad distribution: sd must be > 0 (got {b!r})")
    return Random(p, dist, (a, b))


def _draw(r: Random, rng: np.random.Generator, n: int) -> np.ndarray:
    if r.dist == "uniform":
        return rng.uniform(r.args[0], r.args[1], n)
    if r.dist == "loguniform":
        return np.exp(rng.uniform(math.log(r.args[0]), math.log(r.args[1]), n))
    if r.dist == "normal":
        return rng.normal(r.args[0], r.args[1], n)
    return rng.integers(0, len(r.args), n)


def _plot(d: Any, src: str, keys: dict[str, Param]) -> PlotSpec:
    if not isinstance(d, dict):
        raise _err(src, "plot", "must be a table")
    _unknown(d, _PLOT, src, "plot.")

    def axis_key(k: str, required: bool) -> str | None:
        if k not in d:
            if required:
                raise _err(src, f"plot.{k}", "missing")
            return None
        p = resolve_key(d[k], src, f"plot.{k}")
        if p.key not in keys:
            raise _err(src, f"plot.{k}", f"{d[k]!r} is not swept (swept: {', '.join(keys)})")
        return p.key

    x = axis_key("x", True)
    y = axis_key("y", True)
    assert x is not None and y is not None
    for k in ("x", "y"):
        if keys[x if k == "x" else y].kind == "str":
            raise _err(src, f"plot.{k}", "must be a numeric parameter")
    mets = d.get("metrics", ["R_w", "R_wdot", "delay_s"])
    if not isinstance(mets, list) or not mets or any(m not in METRICS for m in mets):
        raise _err(src, "plot.metrics", f"must be a non-empty list of {', '.join(METRICS)} (got {mets!r})")
    regions = []
    regs = d.get("region", [])
    if not isinstance(regs, list):
        raise _err(src, "plot.region", "must be an array of tables ([[plot.region]])")
    for j, r in enumerate(regs, 1):
        w = f"plot.region[{j}]"
        if not isinstance(r, dict):
            raise _err(src, w, "must be a table")
        _unknown(r, _REGION, src, f"{w}.")
        xy = []
        for k in ("x", "y"):
            v = r.get(k)
            if (not isinstance(v, list) or len(v) != 2
                    or any(isinstance(e, bool) or not isinstance(e, int | float) for e in v)
                    or not v[0] <= v[1]):
                raise _err(src, f"{w}.{k}", f"must be [lo, hi] with lo <= hi (got {v!r})")
            xy.append((float(v[0]), float(v[1])))
        label = r.get("label", "")
        if not isinstance(label, str):
            raise _err(src, f"{w}.label", "must be a string")
        regions.append(Region(xy[0], xy[1], label))
    flags = {}
    for k in ("log_x", "log_y", "stability"):
        v = d.get(k, False)
        if not isinstance(v, bool):
            raise _err(src, f"plot.{k}", f"must be true or false (got {v!r})")
        flags[k] = v
    return PlotSpec(x, y, tuple(mets), axis_key("facet", False), tuple(regions), **flags)


def _check_groups(seen: dict[str, Param], base: scenario.Scenario, src: str) -> None:
    """platform keys need a [platform] base (one with cues for cue_scale); profile keys need one without."""
    plat = base.platform
    for prm in seen.values():
        if prm.group == "platform" and plat is None:
            raise _err(src, "base", f"{prm.key} needs a base scenario with a [platform] table")
        if prm.name == "cue_scale" and plat is not None and not plat.cue.cues:
            raise _err(src, "base", "platform.cue_scale needs a base whose [platform] has [[platform.cue]] "
                       "tables (not pose_csv)")
        if prm.group == "plant" and prm.name in PLATFORM_PARAMS and plat is not None:
            raise _err(src, "base", f"{prm.key}: a [platform] base's channels take it from the platform file")
        if prm.group == "profile" and plat is not None:
            raise _err(src, "base", f"{prm.key}: the base's jack references come from its [platform] cues "
                       "(sweep platform.cue_scale instead)")


def _inputs(root: Path, paths: tuple[Path, ...]) -> tuple[tuple[str, str], ...]:
    """(path relative to ``root``, the sweep's folder: a tree moved whole keeps its names; a digest of
    the bytes) of each file; a missing file digests as empty (its own error follows)."""
    def digest(f: Path) -> str:
        return hashlib.sha256(f.read_bytes() if f.is_file() else b"").hexdigest()[:16]

    return tuple((os.path.relpath(f, root), digest(f)) for f in paths)


def _fingerprint(inputs: tuple[tuple[str, str], ...]) -> str:
    h = hashlib.sha256()
    for name, digest in inputs:
        h.update(name.encode() + b"\0" + digest.encode() + b"\0")
    return h.hexdigest()[:16]


def load(path: str | Path) -> Sweep:
    p = Path(path)
    src = str(p)
    try:
        with p.open("rb") as fh:
            doc = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"{src}: cannot read sweep: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{src}: not valid TOML: {exc}") from None
    _unknown(doc, _TOP, src, "")
    name = doc.get("name", p.stem)
    desc = doc.get("description", "")
    for k, v in (("name", name), ("description", desc)):
        if not isinstance(v, str):
            raise _err(src, k, "must be a string")
    if "base" not in doc or not isinstance(doc["base"], str):
        raise _err(src, "base", "missing (the base scenario TOML, relative to this file)")
    base = (p.parent / doc["base"]).resolve()
    if not base.is_file():
        raise _err(src, "base", f"no such file: {base}")
    base_scn = scenario.load(base)  # a bad base scenario is its own located ConfigError
    ints = {}
    for k, default, lo in (("samples", 1, 1), ("seed", 0, 0), ("chunk", 64, 1)):
        v = doc.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise _err(src, k, f"must be an integer >= {lo} (got {v!r})")
        ints[k] = v
    axes_doc = doc.get("axis", [])
    rand_doc = doc.get("random", [])
    for k, v in (("axis", axes_doc), ("random", rand_doc)):
        if not isinstance(v, list):
            raise _err(src, k, f"must be an array of tables ([[{k}]])")
    axes = tuple(_axis(a, src, f"axis[{j}]") for j, a in enumerate(axes_doc, 1))
    randoms = tuple(_random(r, src, f"random[{j}]") for j, r in enumerate(rand_doc, 1))
    if not axes and not randoms:
        raise _err(src, "axis", "nothing to sweep: give [[axis]] or [[random]] tables")
    seen: dict[str, Param] = {}
    for j, prm in enumerate([a.param for a in axes] + [r.param for r in randoms]):
        where = f"axis[{j + 1}].key" if j < len(axes) else f"random[{j - len(axes) + 1}].key"
        if prm.key in seen:
            raise _err(src, where, f"{prm.key} is swept twice")
        seen[prm.key] = prm
    _check_groups(seen, base_scn, src)
    if randoms and "samples" not in doc:
        raise _err(src, "samples", "missing (number of Monte Carlo draws per grid point)")
    n = math.prod(len(a.values) for a in axes) * ints["samples"]
    if n > MAX_CASES:
        raise _err(src, "samples", f"{n} cases is more than {MAX_CASES}")
    plot = _plot(doc["plot"], src, seen) if "plot" in doc else None
    # the base's own reads (controller, profile and pose CSVs, platform file) and the swept controllers
    ctrl_files = [p.parent / v for a in axes if a.param.key == "controller" for v in a.values]
    sources = tuple(dict.fromkeys(f.resolve() for f in (p, base, *base_scn.sources, *ctrl_files)))
    inputs = _inputs(p.parent.resolve(), sources)
    sw = Sweep(p, name, desc, base, axes, randoms, ints["samples"], ints["seed"], ints["chunk"], plot,
               _fingerprint(inputs), sources, inputs)
    rng = np.random.default_rng(ints["seed"])
    for r in randoms:
        sw.draws[r.param.key] = _draw(r, rng, n)
    for a in axes:
        if a.param.key == "controller":
            for j, v in enumerate(a.values):
                if not (p.parent / v).is_file():
                    raise _err(src, f"axis.values[{j}]", f"no such controller file: {p.parent / v}")
    return sw
