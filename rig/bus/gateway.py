"""The bus fault injector in a run (controller_c/tools/gateway.c, docs/faults.md).

A scenario with a ``[bus]`` table (rig.inputs.busfaults) runs with two interfaces: the controller,
rig_host (references, recording) and the harness on ``interface`` (the controller side, e.g.
vcan0); the plant emulator on :func:`drive_side` (vcan1). The gateway forwards every frame
between them with the scenario's faults. The recording is the controller side's: what the
controller saw, the faults included; the emulator's truth frames (0x280+n) are exempt from every
fault that names no IDs, so scoring keeps its truth.
"""

from __future__ import annotations

import re
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import IO

from rig.bus.canif import bring_up_vcan, interface_state
from rig.errors import ConfigError, ProcessError, RigError
from rig.paths import BUILD_HINT

READY_TIMEOUT_S = 30.0


def drive_side(interface: str) -> str:
    """vcanN -> vcan(N+1): the drives' side of the gateway."""
    m = re.fullmatch(r"vcan(\d+)", interface)
    if m is None:
        raise ConfigError(f"{interface}: the bus fault injector ([bus] in the scenario) runs between two "
                          f"vcan interfaces only (vcanN and vcanN+1)")
    return f"vcan{int(m.group(1)) + 1}"


def gateway_cmd(gateway_bin: Path, interface: str, config: Path, stats: Path) -> list[str]:
    return [str(gateway_bin), "--ctrl", interface, "--drive", drive_side(interface), "--config", str(config),
            "--stats-json", str(stats)]


def start_gateway(gateway_bin: Path, interface: str, config_text: str, out_dir: Path,
                  start: Callable[[list[str], Path, int | None], subprocess.Popen[bytes]]
                  ) -> subprocess.Popen[bytes]:
    """Write the config, bring up the drive side if needed, start the gateway, wait for READY.

    ``start(cmd, log, stdout)`` is the harness's process starter (it keeps the log and the
    parent-death signal); the caller stops the process on every exit path.
    """
    if not gateway_bin.exists():
        raise RigError(f"{gateway_bin} not found: {BUILD_HINT}")
    drive = drive_side(interface)
    if interface_state(drive) != "up":
        bring_up_vcan(drive)
    cfg = out_dir / "gateway.cfg"
    cfg.write_text(config_text)
    proc = start(gateway_cmd(gateway_bin, interface, cfg, out_dir / "gateway_stats.json"),
                 out_dir / "gateway.log", subprocess.PIPE)
    out: IO[bytes] | None = proc.stdout
    assert out is not None
    line = out.readline().strip()
    if line != b"READY":
        proc.wait(READY_TIMEOUT_S)
        log = (out_dir / "gateway.log").read_text(errors="replace").strip()
        raise ProcessError(f"gateway failed to start (status {proc.returncode}): {log}")
    return proc
