"""The ``[drive]`` table of a scenario (docs/scenarios.md): which profile the drives speak and in
which mode the controller commands them.

    [drive]
    profile = "cia402"   # "rig" (default): the DBC's frames; "cia402": CiA 301/402 drives
    mode = "voltage"     # cia402 only: "voltage" (mode -1, 0x2010 in mV) or "cst" (mode 10)

The emulator is started with ``--profile`` of the table; the controller config of the scenario
must say the same (``profile``, ``drive_mode`` in [controller], docs/controller.md): a scenario
whose table and controller config disagree is a located error, so a run never silently speaks
another profile than the one its file names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.errors import ConfigError
from rig.inputs import ctrlconfig

PROFILES = ("rig", "cia402")
MODES = ("voltage", "cst")
_KEYS = ("profile", "mode")


@dataclass(frozen=True)
class DriveOptions:
    profile: str = "rig"
    mode: str = "voltage"


def load_drive(doc: Any, src: str, controller: Path) -> DriveOptions:
    """The [drive] table (None: absent), checked against the controller config at ``controller``."""
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ConfigError(f"{src}: drive: must be a table")
    for k in doc:
        if k not in _KEYS:
            raise ConfigError(f"{src}: drive.{k}: unknown key (allowed: {', '.join(_KEYS)})")
    profile, mode = doc.get("profile", "rig"), doc.get("mode", "voltage")
    for key, value, allowed in (("profile", profile, PROFILES), ("mode", mode, MODES)):
        if value not in allowed:
            raise ConfigError(f"{src}: drive.{key}: must be one of {', '.join(allowed)} (got {value!r})")
    if profile == "rig" and "mode" in doc:
        raise ConfigError(f"{src}: drive.mode: only for profile = \"cia402\"")
    cfg = ctrlconfig.load(controller)
    if cfg.profile != profile or (profile == "cia402" and cfg.drive_mode != mode):
        raise ConfigError(f"{src}: drive: profile = {profile!r}, mode = {mode!r}, but the controller config "
                          f"{controller} has profile = {cfg.profile}, drive_mode = {cfg.drive_mode}")
    return DriveOptions(profile, mode)
