"""plant_py.faults on its own: what a channel reports under each fault kind (the semantics in the
module's docstring and docs/faults.md), value by value, and when a freeze starts and ends."""

from __future__ import annotations

from plant_py.config import PlantFault
from plant_py.faults import ChannelReport, FaultInjector


def _f(kind: str, ch: tuple[int, ...] = (2,), t: float = 1.0, dur: float = 0.5,
       counts: int = 0) -> PlantFault:
    return PlantFault(kind, ch, t, dur, counts)


def test_each_kind_reports_what_its_semantics_say() -> None:
    inj = FaultInjector([], 4)
    assert inj.report(1, 123, []) == ChannelReport(counts=123, fault=False, silent=False, junk=False)
    assert inj.report(1, 123, [_f("silence")]) == ChannelReport(None, True, True, False)
    assert inj.report(1, 123, [_f("drop_feedback")]) == ChannelReport(None, True, False, False)
    assert inj.report(1, 123, [_f("malformed_frames")]) == ChannelReport(123, True, False, True)
    assert inj.report(1, 123, [_f("encoder_glitch", counts=-40)]) == ChannelReport(83, True, False, False)
    # silence wins over everything (nothing at all goes out), in any order
    assert inj.report(1, 5, [_f("malformed_frames"), _f("silence")]) == ChannelReport(None, True, True, False)


def test_a_freeze_latches_the_counts_of_its_first_cycle_until_it_ends() -> None:
    inj = FaultInjector([], 2)
    frz = _f("freeze_encoder")
    assert inj.report(1, 100, [frz]) == ChannelReport(100, True, False, False)
    assert inj.report(1, 150, [frz]) == ChannelReport(100, True, False, False)
    assert inj.report(0, 150, []).counts == 150  # the other channel is not frozen
    # file order: a glitch listed before the freeze is frozen with it, one after adds to the frozen value
    assert inj.report(1, 170, [_f("encoder_glitch", counts=7), frz]).counts == 100
    assert inj.report(1, 170, [frz, _f("encoder_glitch", counts=7)]).counts == 107
    # a cycle with another fault but no freeze ends it: the next freeze latches anew
    assert inj.report(1, 200, [_f("malformed_frames")]).counts == 200
    assert inj.report(1, 210, [frz]).counts == 210
    assert inj.report(1, 220, []) == ChannelReport(220, False, False, False)  # healthy: ended too
    assert inj.report(1, 230, [frz]).counts == 230


def test_active_and_silenced_follow_the_windows_and_channels() -> None:
    sil, drop = _f("silence", (1, 3), 1.0, 0.5), _f("drop_feedback", (3, 9), 1.2, 0.1)
    inj = FaultInjector([sil, drop], 4)
    assert inj
    assert not FaultInjector([_f("silence", (5,))], 4)  # no channel of this node
    assert inj.active(0.99) == [[], [], [], []]
    assert inj.active(1.0) == [[sil], [], [sil], []]
    assert inj.active(1.25) == [[sil], [], [sil, drop], []]
    assert inj.active(1.5) == [[], [], [], []]  # [t_s, t_s + duration_s)
    assert [inj.silenced(i, 1.0) for i in range(4)] == [True, False, True, False]
    assert [inj.silenced(i, 1.5) for i in range(4)] == [False] * 4
    assert not inj.silenced(2, 0.9)


def test_freezes_end_for_operational_nodes_only() -> None:
    """end_freezes: a node that is operational had a cycle without fault answered elsewhere, so its
    freeze ends (the next freeze holds the counts of then); a node not operational keeps it."""
    from protocol import HB_OPERATIONAL, HB_PREOP

    fz = PlantFault("freeze_encoder", (1, 2), 0.0, 1.0)
    inj = FaultInjector([fz], 2)
    assert inj.report(0, 100, [fz]).counts == 100 and inj.report(1, 200, [fz]).counts == 200
    inj.end_freezes([HB_OPERATIONAL, HB_PREOP])
    assert inj.report(0, 150, [fz]).counts == 150  # a new freeze, at the counts of now
    assert inj.report(1, 250, [fz]).counts == 200  # still the old one
    inj.end_freeze(1)
    assert inj.report(1, 260, [fz]).counts == 260


def test_events_apply_at_their_time_to_every_listed_channel() -> None:
    from plant_py import ChannelParams, Plant
    from plant_py.config import PlantEvent
    from plant_py.faults import EventSchedule

    plant = Plant([ChannelParams()] * 2)
    ev = EventSchedule([PlantEvent(0.0, (1, 2), {"load_Nm": 0.2}),
                        PlantEvent(0.0, (2,), {"J_kgm2": 5e-3}), PlantEvent(1.0, (2,), {"load_Nm": 0.4})])
    assert ev.due_at(0.0) and ev.apply_due(plant) == 2  # both due at t = 0, counted
    assert plant.params[0].load_Nm == 0.2 and plant.params[1].load_Nm == 0.2
    assert plant.params[1].J_kgm2 == 5e-3
    assert ev.next_t_s == 1.0 and not ev.due_at(0.999) and ev.due_at(1.0)  # due exactly at its time
    assert ev.apply_due(plant) == 0  # the plant is still at t = 0
    assert ev.pending


def test_added_events_go_after_pending_ones_of_their_time_and_sdo_writes_merge() -> None:
    """EventSchedule.add (the SDO writes of 0x2300): an event goes after the pending ones of the
    same or an earlier time and before later ones; an "sdo" event of the same channels and time
    still pending takes the new changes (one cycle's writes apply as one event); a scenario
    event, other channels or another time do not merge; an applied event is never merged into."""
    from plant_py import ChannelParams, Plant
    from plant_py.config import TIME_TOL_S, PlantEvent
    from plant_py.faults import EventSchedule

    a, b = PlantEvent(1.0, (1,), {"load_Nm": 0.1}), PlantEvent(2.0, (1,), {"load_Nm": 0.2})
    ev = EventSchedule([b, a])
    s1 = PlantEvent(1.0, (1,), {"J_kgm2": 5e-3}, source="sdo")
    ev.add(s1)
    assert ev.events == [a, s1, b]
    ev.add(PlantEvent(1.0, (1,), {"ks_Nm_rad": 0.5}, source="sdo"))  # same time and channels: merged
    assert len(ev.events) == 3 and s1.changes == {"J_kgm2": 5e-3, "ks_Nm_rad": 0.5}
    s2 = PlantEvent(1.0, (2,), {"J_kgm2": 6e-3}, source="sdo")  # other channel: its own
    s3 = PlantEvent(1.5, (1,), {"J_kgm2": 7e-3}, source="sdo")  # other time: its own
    s4 = PlantEvent(1.0, (1,), {"load_Nm": 0.3})  # a scenario event: its own, after the others
    s0 = PlantEvent(0.5, (1,), {"load_Nm": 0.05}, source="sdo")
    for e in (s2, s3, s4, s0):
        ev.add(e)
    assert ev.events == [s0, a, s1, s2, s4, s3, b]
    plant = Plant([ChannelParams()] * 2)
    plant.t_s = 1.0
    assert ev.apply_due(plant) == 5 and ev.applied == {"scenario": 2, "sdo": 3}
    assert plant.params[0].J_kgm2 == 5e-3 and plant.params[1].J_kgm2 == 6e-3
    assert plant.params[0].load_Nm == 0.3 and plant.params[0].ks_Nm_rad == 0.5
    late = PlantEvent(1.0, (1,), {"J_kgm2": 8e-3}, source="sdo")  # s1 is applied: not merged into
    ev.add(late)
    assert ev.events[ev._next] is late and s1.changes == {"J_kgm2": 5e-3, "ks_Nm_rad": 0.5}
    # due within the float noise of plant time, inclusive at the tolerance itself
    one = EventSchedule([PlantEvent(0.5 + TIME_TOL_S, (1,), {"load_Nm": 0.1})])
    assert one.due_at(0.5) and not one.due_at(0.5 - TIME_TOL_S)
