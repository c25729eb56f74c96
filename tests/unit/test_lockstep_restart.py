"""The restart after a link down in lock-step (docs/faults.md): once every channel is faulted,
nothing paces the loop; when the drives are heard again (a frame of a past cycle) their feedback
is waited for, so the drives catch up and every channel restarts. Through the fake CAN socket;
the test is the drives and the host: the drives answer a cycle late while the controller runs
ahead (a backlog of SYNCs, as a slow emulator after the link comes back) and catch up when the
controller waits."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from tests.unit.test_controller_cli import FakeBus, _boot, _cfg

pytestmark = pytest.mark.unit

EMCY_ID = 0x0FF  # the controller's own node 127
DOWN = range(6, 16)  # cycles whose feedback is lost (the link down)


def _fb(ch: int, k: int) -> bytes:
    return struct.pack("<iHB", 10 * k, 0, k)


def test_every_channel_restarts_after_a_link_down(c_build: Path, tmp_path: Path) -> None:
    n_cycles = 40
    bus = FakeBus(c_build, tmp_path, _cfg(sync_timeout_s=0.5, peer_timeout_s=5.0), "--cycles", str(n_cycles))
    _boot(bus)
    assert bus.recv() == (0x000, bytes([1, 0]))
    assert bus.conn is not None
    pending: list[int] = []  # SYNCs the lagging drives have not answered yet
    flags: dict[int, list[int]] = {}
    emcy: list[tuple[int, int]] = []
    k = 0
    while True:
        try:
            bus.conn.settimeout(0.1 if k > DOWN.stop else 5.0)
            can_id, data = bus.recv()
        except TimeoutError:  # socket.timeout is TimeoutError since 3.10
            # the controller waits for feedback: the drives catch up on their backlog
            for j in pending:
                for ch in range(4):
                    bus.send(0x181 + ch, _fb(ch, j))
            pending.clear()
            continue
        if can_id == EMCY_ID:
            emcy.append((k, struct.unpack("<H", data[:2])[0]))
        elif can_id == 0x080:
            k = data[0]
            for ch in range(4):
                bus.send(0x681 + ch, struct.pack("<iB", 0, k))
            if k < DOWN.start:
                for ch in range(4):
                    bus.send(0x181 + ch, _fb(ch, k))
            elif k >= DOWN.stop:
                pending.append(k)
                if len(pending) > 1:  # a cycle behind: answer the oldest SYNC (late)
                    j = pending.pop(0)
                    for ch in range(4):
                        bus.send(0x181 + ch, _fb(ch, j))
        elif 0x201 <= can_id <= 0x204:
            flags.setdefault(data[4], []).append(data[5])
            if data[5] & 0x08 and can_id == 0x204:  # the last shutdown command: the run is over
                break
        elif can_id == 0x000:
            break
    rc, _out, err = bus.finish()
    assert rc == 0, err
    stats = json.loads(bus.stats.read_text())
    sup = stats["supervision"]
    print(stats["late_feedback"], stats["stale_frames"], sup, emcy)
    assert sup["channel_faults"] == [1, 1, 1, 1]
    assert sup["restarts"] == [1, 1, 1, 1], sup
    assert stats["cycles"] == n_cycles
    # after the restart the channels run normally to the end: no fault flag in the last cycles
    assert all(not f & 0x10 for f in flags[n_cycles - 1][:4])
    assert [c for _k, c in emcy].count(0x0000) == 4
