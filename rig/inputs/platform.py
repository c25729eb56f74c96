"""A scenario's ``[platform]`` table: the platform geometry, the cue, and the cockpit's bounds.

```toml
[platform]
file = "../platform/memo.toml"      # relative to the scenario (default: the repo's platform/memo.toml)
mass_kg = 500.0                     # any top-level key of the platform file overrides it
[platform.jack2]                    # per-jack overrides (jack1..jack4)
rotor_kgm2 = 6e-4
[[platform.cue]]                    # one or more DOF cues (rig.inputs.cues) ...
dof = "heave"
fraction = 0.5
[[platform.cue]]
dof = "pitch"
fraction = -0.3
# pose_csv = "pose.csv"             # ... or a pose CSV instead of the cues
[acceptance.platform]               # the cockpit's bounds (number or "off")
heave_err_max_mm = 5.0
angle_err_max_deg = 0.5
```

With ``[platform]`` the four channels' references are the jacks' (``PlatformReferences``): the
scenario may not have a ``[profile]`` table. docs/platform.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant_py import platform as pf
from rig.errors import ConfigError
from rig.inputs import cues
from rig.inputs.acceptance import PlatformBounds

DEFAULT_FILE = pf.DEFAULT_FILE
_KEYS = ("file", "cue", "pose_csv", *(f"jack{i}" for i in range(1, pf.N_JACKS + 1)))
_BOUND_KEYS = ("R_w_max", "R_wdot_max", "delay_max_s", "heave_err_max_mm", "angle_err_max_deg")


@dataclass(frozen=True)
class PlatformSpec:
    file: Path
    table: dict[str, Any]  # the platform table after the scenario's overrides
    geometry: pf.Geometry
    excursion: np.ndarray  # heave m, roll, pitch, yaw rad
    cue: cues.PoseCue
    bounds: PlatformBounds
    pose_csv: Path | None = None  # the pose file (None: the cues give the pose)

    def references(self) -> cues.PlatformReferences:
        return cues.PlatformReferences(self.geometry, self.cue)


def _bounds(acc: Any, src: str) -> PlatformBounds:
    if acc is None:
        return PlatformBounds()
    if not isinstance(acc, dict):
        raise ConfigError(f"{src}: acceptance.platform: must be a table")
    for k in acc:
        if k not in _BOUND_KEYS:
            raise ConfigError(f"{src}: acceptance.platform.{k}: unknown key "
                              f"(allowed: {', '.join(_BOUND_KEYS)})")
    d = PlatformBounds()
    vals: dict[str, float | None] = {}
    for k in _BOUND_KEYS:
        if k not in acc:
            vals[k] = getattr(d, k)
            continue
        v = acc[k]
        if v == "off":
            vals[k] = None
        elif isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)) or v < 0:
            raise ConfigError(f"{src}: acceptance.platform.{k}: must be a number >= 0 or \"off\" (got {v!r})")
        else:
            vals[k] = float(v)
    return PlatformBounds(**vals)


def load_platform(doc: dict[str, Any], src: str, base_dir: Path) -> PlatformSpec | None:
    """The scenario's [platform] (None without one); every error is a ConfigError naming the key."""
    if "platform" not in doc:
        if isinstance(doc.get("acceptance"), dict) and "platform" in doc["acceptance"]:
            raise ConfigError(f"{src}: acceptance.platform: only with a [platform] table")
        return None
    t = doc["platform"]
    if not isinstance(t, dict):
        raise ConfigError(f"{src}: platform: must be a table")
    if "profile" in doc:
        raise ConfigError(f"{src}: profile: not with [platform] (the jacks' references come from its cues)")
    try:
        f, table = pf.scenario_table(t, src, base_dir)  # the emulator reads it the same way
        geo = pf.geometry_from_table(table, f"{src}: platform ({f.name})")
        exc_ = pf.excursions_from_table(table, f"{src}: platform ({f.name})")
    except pf.PlatformError as e:
        raise ConfigError(str(e)) from None
    if ("cue" in t) == ("pose_csv" in t):
        raise ConfigError(f"{src}: platform: needs either [[platform.cue]] tables or pose_csv (not both)")
    pose_csv = None if "cue" in t else base_dir / str(t["pose_csv"])
    if pose_csv is None:
        cue = cues.cues_from_table(t["cue"], [float(x) for x in exc_], f"{src}: platform.cue")
    else:
        cue = cues.pose_from_csv(pose_csv)
        q0 = cue.sample(np.zeros(1))[0][0]
        if np.max(np.abs(q0)) > 1e-9:
            raise ConfigError(f"{src}: platform.pose_csv: the pose must start at neutral (the jacks start "
                              f"there), got {pf.format_pose(q0)} at t = 0")
    acc: dict[str, Any] = doc["acceptance"] if isinstance(doc.get("acceptance"), dict) else {}
    return PlatformSpec(f, table, geo, exc_, cue, _bounds(acc.get("platform"), src), pose_csv)
