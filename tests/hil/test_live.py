"""The live view over a real bus (docs/live.md): `rig run --live` serves a lock-step and a real-time
run while a WebSocket client (websocket-client, not the server's SDK) is subscribed to every topic.

* The client receives at least 95 % of the recorded messages of a per-channel topic, in the
  recording's order and with its timestamps (compared against each run's MCAP).
* In real time it receives them while the run goes on (before the run's last frame).
* The lock-step run with --live has the same counts, commands and scores as one without.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rig.bus.plantserver import PlantServer
from rig.record.canlog import read_canlog
from rig.record.extract import extract_cycles
from rig.record.mcapfile import run_topics
from rig.runner import run_scenario
from tests.foxglove_client import LiveClient

REPO = Path(__file__).resolve().parents[2]
LOCKSTEP, REALTIME = REPO / "scenarios" / "nominal_wr1.toml", REPO / "scenarios" / "realtime_wr1.toml"
TOPIC = "/ch2/feedback"
pytestmark = pytest.mark.usefixtures("no_strays")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _mcap_topic(path: Path, topic: str) -> list[tuple[int, dict[str, Any]]]:
    """(log time ns, message) of one topic in the MCAP's own order."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return [(m.log_time, json.loads(m.data)) for _s, c, m in make_reader(fh).iter_messages(
            log_time_order=False) if c.topic == topic]


@pytest.fixture(scope="module")
def live_suite(vcan: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, LiveClient, str]]:
    """`rig run --live PORT --live-wait` of both scenarios, a client subscribed to every topic from
    before the first run: (out folder, the client, rig run's output)."""
    out = tmp_path_factory.mktemp("live")
    port = _free_port()
    log = out / "rig_run.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "run", "--live", str(port), "--live-wait",
                                 "600", "--out", str(out / "runs"), "--interface", vcan, str(LOCKSTEP),
                                 str(REALTIME)], stdout=fh, stderr=subprocess.STDOUT, cwd=REPO)
    client = None
    try:
        client = LiveClient(f"ws://127.0.0.1:{port}", connect_timeout_s=300)
        client.subscribe({t for t, _ in run_topics(range(1, 5))})
        rc = proc.wait(900)
        assert client.wait_closed(60), "the server did not close after the suite"
        text = log.read_text(errors="replace")
        assert rc in (0, 1), f"rig run --live exited {rc}:\n{text[-3000:]}"
        yield out / "runs", client, text
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def _run_dir(runs: Path, name: str) -> Path:
    (d,) = [p for p in runs.iterdir() if p.is_dir() and p.name.endswith(name)]
    return d


def _received_in(client: LiveClient, topic: str, recorded: list[tuple[int, dict[str, Any]]]
                 ) -> list[tuple[int, dict[str, Any]]]:
    lo, hi = recorded[0][0], recorded[-1][0]
    return [m for m in client.got.get(topic, []) if lo <= m[0] <= hi]


@pytest.mark.parametrize("name", ["nominal_wr1", "realtime_wr1"])
def test_a_client_receives_the_recorded_messages_in_order_with_their_timestamps(
        live_suite: tuple[Path, LiveClient, str], name: str) -> None:
    runs, client, text = live_suite
    d = _run_dir(runs, name)
    recorded = _mcap_topic(d / "recording.mcap", TOPIC)
    assert len(recorded) >= 300, f"{name}: {len(recorded)} {TOPIC} messages recorded"
    got = _received_in(client, TOPIC, recorded)
    print(f"{name}: {len(got)} of {len(recorded)} {TOPIC} messages received live")
    assert len(got) >= 0.95 * len(recorded), f"{name}: {len(got)} of {len(recorded)} received"
    it = iter(recorded)  # in the recording's order: each received message is the next recorded one or later
    assert all(any(m == r for r in it) for m in got), f"{name}: out of order, or not as recorded"
    summary = json.loads((d / "summary.json").read_text())
    live = summary["live"]
    assert live["messages"] == live["published"] + live["dropped"] and live["clients_max"] == 1, live
    assert "rig: live view on ws://127.0.0.1:" in text and "rig: live view: " in text


@pytest.mark.realtime  # its verdict depends on wall-clock time: when the messages arrived
def test_real_time_messages_arrive_while_the_run_goes_on(live_suite: tuple[Path, LiveClient, str]) -> None:
    runs, client, _text = live_suite
    d = _run_dir(runs, "realtime_wr1")
    frames = read_canlog(d / "recording.canlog")
    t_last_s = frames[-1][0] / 1e9  # the kernel's receive time of the run's last frame (CLOCK_REALTIME)
    arrived = [a for (t, _m), a in zip(client.got[TOPIC], client.arrived[TOPIC], strict=True)
               if t >= frames[0][0]]
    early = [a for a in arrived if a < t_last_s - 1.0]
    print(f"realtime_wr1: {len(early)} of {len(arrived)} {TOPIC} messages arrived > 1 s before the run's end")
    assert early, "the live view delivered the run after it, not during it"


def test_lock_step_with_live_has_the_same_counts_and_scores(
        live_suite: tuple[Path, LiveClient, str], vcan: str, plant_server: PlantServer,
        tmp_path: Path) -> None:
    runs, _client, _text = live_suite
    d = _run_dir(runs, "nominal_wr1")
    without = run_scenario(LOCKSTEP, vcan, tmp_path, plant_server=plant_server)
    with_live = json.loads((d / "summary.json").read_text())
    plain = json.loads((without.out_dir / "summary.json").read_text())
    assert with_live["cycles_done"] == plain["cycles_done"] == 318  # nominal_wr1
    assert with_live["channels"] == plain["channels"]  # every score, to the last digit
    nodes = [1, 2, 3, 4]
    a = extract_cycles(read_canlog(d / "recording.canlog"), nodes)
    b = extract_cycles(read_canlog(without.out_dir / "recording.canlog"), nodes)
    assert (a.counts == b.counts).all() and (a.u_V == b.u_V).all()
