"""rig.bus.vm without booting: the kernel command line that puts rig/bus/guest_init.sh in place of
virtme-ng-init, and the fallback to vng's own boot when that cannot be trusted."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rig.bus import vm
from rig.errors import RigError

pytestmark = pytest.mark.unit

STOCK = "/venv/site-packages/virtme/guest/bin/virtme-ng-init"
VNG_APPEND = ("virtme_hostname=virtme-ng nr_open=1048576 virtme_initmount0=work/boot "
              "virtme_initmount0_fstype=9p console=ttyS0 panic=-1 virtme.exec=`ZWNobyAiaGkgJHgi` quiet "
              "loglevel=1 init=" + STOCK)


def _dry_run_line(append: str, extra: list[str]) -> str:
    return shlex.join(["/usr/bin/qemu-system-x86_64", "-m", "2G", "-kernel", "/boot/vmlinuz",
                       "-append", append, "-initrd", "/proc/self/fd/4", *extra])


def test_the_override_swaps_only_the_init_and_keeps_virtme_ng_init_as_the_fallback() -> None:
    new = vm.rig_init_append(VNG_APPEND, Path("/repo/rig/bus/guest_init.sh"))
    assert new is not None
    words = new.split(" ")
    assert words[-1] == "init=/repo/rig/bus/guest_init.sh"
    assert words[-2] == f"rig_stock_init={STOCK}"
    assert words[:-2] == VNG_APPEND.split(" ")[:-1], "vng's other words are kept, in order"
    assert vm.rig_init_append("console=ttyS0 quiet") is None, "no init= last: not understood"
    assert vm.rig_init_append(new) is None, "already ours"
    assert vm.rig_init_append(VNG_APPEND, Path("/my repo/guest_init.sh")) is None, "no blank in a word"


def test_the_override_survives_vngs_shell_and_qemu_reads_it_back() -> None:
    value = vm.rig_init_append(VNG_APPEND)
    assert value is not None
    opt = vm.append_override(value)
    assert opt.startswith("--qemu-opts=")
    # vng pastes the option's value into the shell command it runs virtme-run with
    assert shlex.split(opt.removeprefix("--qemu-opts=")) == ["-append", value]
    line = _dry_run_line(VNG_APPEND, ["-append", value])
    assert vm.qemu_appends(line) == [VNG_APPEND, value]
    assert vm.qemu_appends("usage: vng ...\n") == []
    assert vm.qemu_appends("qemu -append 'unbalanced") == []


def _fake_vng(tmp_path: Path, qemu_opts: str) -> str:
    """A vng whose --dry-run prints a QEMU command line; --qemu-opts split as vng 1.42's shell does
    ("shell"), split on blanks ("split") or dropped ("ignore")."""
    script = tmp_path / "vng"
    script.write_text(f"""#!{sys.executable}
import shlex, sys
extra = []
for a in sys.argv[1:]:
    if a.startswith("--qemu-opts=") and {qemu_opts!r} != "ignore":
        v = a.removeprefix("--qemu-opts=")
        extra += shlex.split(v) if {qemu_opts!r} == "shell" else v.split()
print("some vng chatter")
print(shlex.join(["qemu-system-x86_64", "-kernel", "k", "-append", {VNG_APPEND!r},
                  "-initrd", "/proc/self/fd/4", *extra]))
""")
    script.chmod(0o755)
    return str(script)


def test_fast_boot_needs_the_dry_run_to_show_the_probe_last(tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(vm.INIT_ENV, raising=False)
    if not os.access(vm.BUSYBOX, os.X_OK):
        pytest.skip(f"no {vm.BUSYBOX}")
    cmds = {}
    for mode in ("shell", "split", "ignore"):
        (tmp_path / mode).mkdir()
        vng = _fake_vng(tmp_path / mode, mode)
        cmds[mode] = vm.vng_command(vng, Path("/boot/k"), [tmp_path], 2, "2G", "true")
    good = cmds["shell"]
    opt, why = vm.fast_boot_option(good)
    assert opt == vm.append_override(vm.rig_init_append(VNG_APPEND) or "") and why == ""
    for mode in ("split", "ignore"):
        opt, why = vm.fast_boot_option(cmds[mode])
        assert opt is None and "did not show" in why, mode
    monkeypatch.setenv(vm.INIT_ENV, "virtme-ng-init")
    assert vm.fast_boot_option(good) == (None, f"{vm.INIT_ENV}=virtme-ng-init")


def test_fast_boot_with_the_installed_vng(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The real vng (when installed): its dry run takes the override, and QEMU gets it last."""
    monkeypatch.delenv(vm.INIT_ENV, raising=False)
    vng = shutil.which("vng")
    if vng is None or not os.access(vm.BUSYBOX, os.X_OK):
        pytest.skip("no vng or busybox here")
    try:
        kernel = vm.find_guest_kernel()
    except RigError:
        pytest.skip("no guest kernel with vcan")
    script = vm.guest_script(["echo", "a b`c'"], ["vcan0"], tmp_path)
    cmd = vm.vng_command(vng, kernel, [tmp_path], 2, "2G", script)
    opt, why = vm.fast_boot_option(cmd)
    assert opt is not None, why
    out = subprocess.run([*cmd, "--dry-run", opt], stdin=subprocess.DEVNULL, capture_output=True, text=True,
                         timeout=60, check=True).stdout
    appends = vm.qemu_appends(out)
    assert len(appends) == 2 and appends[-1].endswith(f" init={vm.GUEST_INIT}")
    assert appends[-1] == vm.rig_init_append(appends[0])


def test_the_guest_init_parses_under_busybox() -> None:
    if not os.access(vm.BUSYBOX, os.X_OK):
        pytest.skip(f"no {vm.BUSYBOX}")
    assert os.access(vm.GUEST_INIT, os.X_OK), "the kernel executes it: it must be executable (git mode 755)"
    assert vm.GUEST_INIT.read_text().startswith(f"#!{vm.BUSYBOX} sh\n")
    subprocess.run([str(vm.BUSYBOX), "sh", "-n", str(vm.GUEST_INIT)], check=True)


def test_the_guest_script_raises_each_interface_with_busybox_ip_when_there_is_one() -> None:
    script = vm.guest_script(["python3", "-c", "print('a b')"], ["vcan0", "vcan1"], Path("/repo"))
    ip = f"{vm.BUSYBOX} ip" if os.access(vm.BUSYBOX, os.X_OK) else "ip"
    for i in ("vcan0", "vcan1"):
        assert f"{ip} link add dev {i} type vcan && {ip} link set up {i}" in script.splitlines()
    assert "python3 -c 'print('\"'\"'a b'\"'\"')'" in script.splitlines()
