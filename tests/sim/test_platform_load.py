"""The platform's loads applied at every step (plant_py.platload) by the emulator and the sim tier.

* The emulator's node driven in lock-step by the controller's own law gives the same counts, cycle
  for cycle, as rig.sim's closed loop, on each of the rig profile's paths (python, c-core, c-loop:
  the C paths call plant_c/platload.c at every step). tests/sim/test_core402_closed_loop.py does
  the same for the cia402 profile's C path against its Python path, frame for frame.
* The selector routes a platform scenario to the fastest path of either profile (the C loop, the
  cia402 C path), and to the Python path when asked.
* The per-channel model with the hook follows the coupled rigid-body model M_theta(theta) theta'' =
  torque - static load, integrated as one system, closely; without the coupling torque it does not.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plant_py import cbind, selector
from plant_py import platform as pf
from plant_py.errors import PlantError
from plant_py.model import ChannelParams
from plant_py.node import PlantNode
from plant_py.platload import PlatformLoad
from protocol import NMT_START, protocol
from protocol.frames import unpack_frame
from rig.inputs.case import load_case
from rig.sim import closedloop
from rig.sim.closedloop import make_law, wire_reference, wire_voltage
from tests.pairnode import PairNode

REPO = Path(__file__).resolve().parents[2]
P = protocol()
SCENARIO = f'''name = "heave_pitch"
controller = "{REPO / "controller_c" / "config" / "memo.ini"}"
[platform]
[[platform.cue]]
dof = "heave"
fraction = 0.5
[[platform.cue]]
dof = "pitch"
fraction = -0.3
delay_s = 0.5
'''


def _node_counts(case: Any, plant_core: str = "auto") -> tuple[np.ndarray, PlantNode]:
    """Counts per cycle from the node's Feedback, the C law closing the loop as the controller does."""
    t = [100.0]
    pn = PairNode(case.scenario.plant, case.node_ids, mode="lockstep", dt_s=case.dt_s, clock=lambda: t[0],
                  plant_core=plant_core)
    node = pn.node
    laws = [make_law("c", ch, case.dt_s) for ch in case.controller.channels]
    counts = np.zeros((case.cycles, 4), dtype=np.int64)
    try:
        node.start()
        pn.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
        for k0 in range(case.cycles):
            k = k0 % 240 + 1
            t[0] += case.dt_s
            out = pn.send(P.sync.frame_id, P.sync.pack(k))
            fb = {}
            for raw in out:
                cid, dlc, data = unpack_frame(raw)
                kind = P.classify(cid)
                if kind is not None and kind[0] == "feedback":
                    fb[kind[1]] = P.kinds["feedback"].fmt.unpack(data[:dlc])[0]
            for i, nd in enumerate(case.node_ids):
                counts[k0, i] = fb[nd]
                u = laws[i].step(fb[nd], wire_reference(float(case.w_ref_rad_s[k0, i])))
                pn.send(P.frame_id("command", nd), P.kinds["command"].pack(wire_voltage(u), k, 0))
        return counts, node
    finally:
        pn.close()


@pytest.fixture(scope="module")
def heave_pitch(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any]:
    """The case and rig.sim's closed loop of it (the Python term)."""
    f = tmp_path_factory.mktemp("platform") / "hp.toml"
    f.write_text(SCENARIO)
    case = load_case(f)
    return case, closedloop.simulate(case.scenario)


@pytest.mark.parametrize("plant_core, path", [("python", "python"), ("c-core", "c-core"), ("auto", "c-loop")])
def test_each_path_gives_the_counts_of_the_sim_with_the_platform_loads(heave_pitch: tuple[Any, Any],
                                                                       plant_core: str, path: str) -> None:
    case, sim = heave_pitch
    if path != "python" and cbind.load_library()[0] is None:
        pytest.skip("libactuator_plant.so not built")
    counts, node = _node_counts(case, plant_core)
    stats = node.get_stats()
    assert stats["plant_path"]["path"] == path, stats["plant_path"]
    assert stats["platform_load_errors"] == 0
    if path == "c-loop":  # every SYNC but the first (which loads the plant into C) ran in C
        assert stats["c_loop"]["syncs"] == case.cycles - 1
    assert np.array_equal(counts, sim.counts)


def _refused(case: Any, plant_core: str, lib: Any) -> tuple[str, PlantError]:
    """(the path, the PlantError) of the heave_pitch case whose load term is broken so that the first
    step is refused."""
    pn = PairNode(case.scenario.plant, case.node_ids, mode="lockstep", dt_s=case.dt_s, clock=lambda: 100.0,
                  plant_core=plant_core)
    try:
        node = pn.node
        if node.path.name == "python":  # the C term there too, so that the same numbers meet model.py's check
            node.plant.load = cbind.CPlatformLoad(case.scenario.plant.platform, lib)
        term = node.plant.load
        assert isinstance(term, cbind.CPlatformLoad)
        term.params.k[0] = -1e9  # a heave rate no platform file passes: K_theta's diagonal < 0
        term.params.move_rad = -1.0  # derived at every step, the first (from rest) too
        node.start()
        pn.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
        pn.send(P.sync.frame_id, P.sync.pack(1))  # no step yet
        with pytest.raises(PlantError) as exc:
            pn.send(P.sync.frame_id, P.sync.pack(2))
        return node.path.name, exc.value
    finally:
        pn.close()


@pytest.mark.parametrize("plant_core, path", [("python", "python"), ("c-core", "c-core"), ("auto", "c-loop")])
def test_a_load_out_of_range_is_the_same_error_on_every_path(heave_pitch: tuple[Any, Any], plant_core: str,
                                                            path: str) -> None:
    """The C paths' refusal (plant_core_sync's PLANT_CORE_ERR_LOAD, the C loop's PL_LOAD_REFUSED) is
    model.py's PlantError word for word: the channel and its refused J, ks and load."""
    case, _ = heave_pitch
    lib = cbind.load_library()[0]
    if lib is None:
        pytest.skip("libactuator_plant.so not built")
    got_path, err = _refused(case, plant_core, lib)
    assert got_path == path
    assert err.field == "load"
    assert re.fullmatch(r"load term: channel [1-4] J \S+, ks \S+, load \S+ out of range", str(err)), err
    if path != "python":
        assert str(err) == str(_refused(case, "python", lib)[1])


def test_a_load_out_of_range_on_the_cia402_c_path_is_the_same_error(heave_pitch: tuple[Any, Any]) -> None:
    """cia402-c (plant402_sync's PLANT_CORE_ERR_LOAD, raised by plant_py/core402.py) words the refusal
    as the Python path does."""
    from tests.unit.test_core402 import Rig

    case, _ = heave_pitch
    lib = cbind.load_library()[0]
    if lib is None:
        pytest.skip("libactuator_plant.so not built")
    pn = PairNode(case.scenario.plant, case.node_ids, mode="lockstep", dt_s=case.dt_s, clock=lambda: 100.0,
                  plant_core="auto", profile="cia402")
    try:
        node = pn.node
        assert node.path.name == "cia402-c"
        term = node.plant.load
        assert isinstance(term, cbind.CPlatformLoad)
        term.params.k[0] = -1e9
        term.params.move_rad = -1.0
        rig = Rig.__new__(Rig)
        rig.bus, rig.node, rig.frames = pn.bus, node, []  # type: ignore[assignment]
        rig.configure("voltage")  # operation enabled: the SYNCs are the C path's
        with pytest.raises(PlantError) as exc:
            for k in range(1, 4):
                pn.send(P.sync.frame_id, P.sync.pack(k))
        assert any(e.path.name == "core402.py" for e in exc.traceback)  # (raised by the C path)
        assert exc.value.field == "load"
        assert str(exc.value) == str(_refused(case, "python", lib)[1])
    finally:
        pn.close()


def test_the_loads_make_a_difference(heave_pitch: tuple[Any, Any]) -> None:
    case, sim = heave_pitch
    # and the loads made a difference: the same run with the neutral loads held constant differs
    const = [ChannelParams(**{**p.__dict__, "J_kgm2": p.J_kgm2 + j, "ks_Nm_rad": k})
             for p, j, k in zip(case.scenario.plant.channels, np.diag(pf.jack_loads(
                 case.scenario.plant.platform, np.zeros(4)).M_kgm2),  # type: ignore[arg-type]
                                np.diag(pf.jack_loads(case.scenario.plant.platform,  # type: ignore[arg-type]
                                                      np.zeros(4)).K_Nm_rad), strict=True)]
    flat = closedloop.simulate_core(case.controller, const, case.w_ref_rad_s, case.wdot_ref_rad_s2)
    assert not np.array_equal(flat.counts, sim.counts)


def test_a_platform_scenario_takes_the_c_path_of_either_profile(heave_pitch: tuple[Any, Any]) -> None:
    case, _ = heave_pitch
    if cbind.load_library()[0] is None:
        pytest.skip("libactuator_plant.so not built")
    for profile, want, name in (("rig", "auto", "c-loop"), ("cia402", "auto", "cia402-c"),
                                ("rig", "python", "python"), ("cia402", "python", "cia402-python")):
        with PairNode(case.scenario.plant, case.node_ids, plant_core=want, profile=profile) as pn:
            node = pn.node
            assert node.path.name == name, (profile, want, node.path_reason)
            # the C paths step the C twin of the term, and so does the node's Python path then
            assert isinstance(node.plant.load, cbind.CPlatformLoad if want == "auto" else PlatformLoad)


def test_a_load_term_the_c_paths_do_not_have_keeps_the_python_path(heave_pitch: tuple[Any, Any],
                                                                   capfd: pytest.CaptureFixture[str]) -> None:
    case, _ = heave_pitch

    class Other:
        errors = 0

        def terms(self, states: Any) -> Any:
            return [0.0] * 4, [0.0] * 4, [0.0] * 4

    for profile in ("rig", "cia402"):
        with PairNode(case.scenario.plant, case.node_ids, plant_core="python", profile=profile) as pn:
            node = pn.node
            node.plant.load = Other()
            capfd.readouterr()
            choice = selector.select(node, "auto")
            assert choice.path is None, profile
            assert "load term the C paths do not have (Other)" in choice.reason, profile
            python = "cia402-python" if profile == "cia402" else "python"
            line = f"plant_py: plant core: {python} (a load term the C paths do not have (Other);"
            assert capfd.readouterr().err.startswith(line), profile


sys.path.insert(0, str(REPO / "bench"))
from bench_platform_load import NoCoupling, coupled_error  # noqa: E402


@pytest.mark.parametrize("load_cls, dt, lo, hi", [(PlatformLoad, 0.002, 0.0, 0.01),
                                                 (PlatformLoad, 0.02, 0.0, 0.07),
                                                 (NoCoupling, 0.002, 0.2, 1.0),
                                                 (NoCoupling, 0.02, 0.2, 1.0)])
def test_the_hook_follows_the_coupled_rigid_body(load_cls: type[PlatformLoad], dt: float, lo: float,
                                                 hi: float) -> None:
    # the 20 ms step (the emulator's) carries the coupling one step late: a few % here, open loop;
    # without the coupling torque the error is tens of %
    assert lo < coupled_error(load_cls, dt) < hi
