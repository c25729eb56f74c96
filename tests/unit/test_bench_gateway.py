"""bench/bench_gateway.py --fake: the real gateway binary forwarding between two fake CAN sockets
(controller_c/tests/fakecan.c with two connections), natively, without SocketCAN. Checks that every
frame comes through unchanged on the other side; the timing is the benchmark's to print."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from rig.paths import REPO

pytestmark = pytest.mark.unit


def _bench():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("bench_gateway", REPO / "bench" / "bench_gateway.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gateway_forwards_every_frame_between_fake_sockets(c_build: Path) -> None:
    us = _bench().measure_fake(200)  # raises when a frame is lost or changed
    assert len(us) == 200 and (us > 0).all()
