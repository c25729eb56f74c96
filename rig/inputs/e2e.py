"""The ``[e2e]`` table of a scenario: end-to-end protection of Command and Feedback (protocol/e2e.py,
docs/faults.md "End-to-end protection").

<!-- snippet: partial -->
```toml
[e2e]
enabled = true   # the emulator appends / checks the CRC; the controller config must say e2e = 1
```

Off by default. Both ends must agree (a CRC one side does not expect makes every frame a wrong
length): the scenario's ``enabled`` is checked against the controller config's ``e2e`` key, and a
mismatch is a ConfigError naming the scenario, the key and the controller config (exit 2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rig.errors import ConfigError
from rig.inputs import ctrlconfig

_KEYS = ("enabled",)


def load_e2e(scenario: dict[str, Any], src: str, controller: Path) -> bool:
    """The scenario's [e2e] table (absent: off) as a flag, checked against the controller config."""
    doc = scenario.get("e2e")
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ConfigError(f"{src}: e2e: must be a table")
    for k in doc:
        if k not in _KEYS:
            raise ConfigError(f"{src}: e2e.{k}: unknown key (allowed: {', '.join(_KEYS)})")
    enabled = doc.get("enabled", False)
    if not isinstance(enabled, bool):
        raise ConfigError(f"{src}: e2e.enabled: must be true or false (got {enabled!r})")
    cfg = ctrlconfig.load(controller)
    if bool(cfg.e2e) != enabled:
        said = "true" if enabled else "false (or no [e2e] table)"
        raise ConfigError(f"{src}: e2e.enabled: {said}, but the controller config {controller} has "
                          f"e2e = {cfg.e2e} (both ends must agree)")
    if enabled and cfg.profile != "rig":
        raise ConfigError(f"{src}: e2e.enabled: only for the rig profile (CiA 402 drives have no E2E; "
                          f"the controller config {controller} has profile = {cfg.profile})")
    return enabled
