"""SocketCAN interface checks and bring-up (no traffic is generated here)."""

from __future__ import annotations

import errno
import os
import socket
import subprocess
from pathlib import Path

from rig.errors import InterfaceError

_NO_CAN_KERNEL = (
    "this kernel has no SocketCAN (AF_CAN: address family not supported). "
    "Run inside the VM of docs/reference.md §7: `rig vm -- <command>` (./run.sh and ./test.sh do it for you)"
)


def kernel_has_can() -> bool:
    """True when AF_CAN raw sockets can be opened on this kernel."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        if exc.errno in (errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT):
            return False
        raise
    s.close()
    return True


def interface_state(name: str) -> str | None:
    """'up', 'down', or None when the interface does not exist."""
    base = Path("/sys/class/net") / name
    if not base.exists():
        return None
    try:
        flags = int((base / "flags").read_text(), 16)
    except OSError:
        return None
    return "up" if flags & 0x1 else "down"


def bring_up_vcan(name: str) -> None:
    """Make sure virtual CAN interface `name` exists and is up, or say exactly what to run.

    Raises InterfaceError with the commands a user must run when this process lacks the rights.
    """
    if not kernel_has_can():
        raise InterfaceError(f"{name}: {_NO_CAN_KERNEL}")
    state = interface_state(name)
    if state == "up":
        return
    cmds: list[list[str]] = []
    if state is None:
        if not name.startswith("vcan"):
            raise InterfaceError(f"{name}: no such device (a real CAN interface must be set up by you: "
                                 f"`ip link set {name} up type can bitrate 1000000`); see README")
        cmds += [["modprobe", "vcan"], ["ip", "link", "add", "dev", name, "type", "vcan"]]
    cmds.append(["ip", "link", "set", "up", name])
    if os.geteuid() != 0:
        how = " && ".join("sudo " + " ".join(c) for c in cmds)
        raise InterfaceError(f"{name}: {'no such device' if state is None else 'interface is down'}; "
                             f"bring it up with: {how}")
    for c in cmds:
        r = subprocess.run(c, capture_output=True, text=True)
        if r.returncode != 0 and not (c[0] == "modprobe" and interface_state(name) is not None):
            raise InterfaceError(f"{name}: `{' '.join(c)}` failed: {r.stderr.strip() or r.returncode}")
    if interface_state(name) != "up":
        raise InterfaceError(f"{name}: still not up after bring-up")


def check_interface(name: str) -> None:
    """Fail with a clear message unless `name` is an existing, up CAN interface."""
    if not kernel_has_can():
        raise InterfaceError(f"{name}: {_NO_CAN_KERNEL}")
    state = interface_state(name)
    if state is None:
        raise InterfaceError(f"{name}: no such device; see README")
    if state != "up":
        raise InterfaceError(f"{name}: interface is down (`ip link set up {name}`); see README")
