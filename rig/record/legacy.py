"""Recordings made before the references moved off the drives' RPDO2 COB-IDs.

Until the change that put the host's Reference_ChN on 0x680 + node (docs/architecture.md, bus
table; docs/reference.md §8), rig_host sent them on 0x300 + node, the COB-ID of RPDO2 of drive n
in the CiA 301 pre-defined connection set. An old ``.canlog`` / MCAP therefore has its references
there. ``legacy_reference_map`` finds them: when a recording has no frame on the new reference
IDs of its nodes but has 5-byte frames on 0x300 + node, those are read as the references
(the payload layout is unchanged). A recording that has both keeps only the new ones.
"""

from __future__ import annotations

from collections.abc import Sequence

from protocol import protocol
from rig.record.canlog import Frame

LEGACY_REFERENCE_BASE = 0x300  # the host's references before the move (RPDO2 of drive n)


def legacy_reference_map(frames: Sequence[Frame], node_ids: Sequence[int]) -> dict[int, int]:
    """{old COB-ID: new COB-ID} when `frames` carry their references on 0x300 + node, else {}."""
    p = protocol()
    new_len = p.kinds["reference"].length
    new_ids = {p.frame_id("reference", n) for n in node_ids}
    old = {LEGACY_REFERENCE_BASE + n: p.frame_id("reference", n) for n in node_ids}
    seen_old = False
    for _t, cid, data, _tx in frames:
        if cid in new_ids:
            return {}
        if cid in old and len(data) == new_len:
            seen_old = True
    return old if seen_old else {}
