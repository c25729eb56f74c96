"""Regenerate protocol/test_vectors.txt with cantools (the reference codec).

``python -m protocol.make_vectors``; review the diff: the first rows were
checked by hand (e.g. -12.345 V -> raw -12345 -> c7 cf ff ff).
"""

from __future__ import annotations

from protocol import VECTORS_PATH, protocol

CASES: list[tuple[str, dict[str, float]]] = [
    ("SYNC", {"SYNC_Counter": 1}), ("SYNC", {"SYNC_Counter": 240}),
    ("NMT", {"NMT_Command": 1, "NMT_NodeID": 0}),
    ("Feedback_Node1", {"FB_Counts": 0, "FB_Status": 0, "FB_SyncCounter": 1}),
    ("Feedback_Node2", {"FB_Counts": -1, "FB_Status": 5, "FB_SyncCounter": 240}),
    ("Feedback_Node3", {"FB_Counts": 2147483647, "FB_Status": 0x1F, "FB_SyncCounter": 17}),
    ("Feedback_Node4", {"FB_Counts": -2147483648, "FB_Status": 2, "FB_SyncCounter": 99}),
    ("Command_Node1", {"CMD_Voltage": -12.345, "CMD_SyncCounter": 7, "CMD_Flags": 1}),
    ("Command_Node2", {"CMD_Voltage": 0.0, "CMD_SyncCounter": 1, "CMD_Flags": 0}),
    ("Command_Node3", {"CMD_Voltage": 60.0, "CMD_SyncCounter": 240, "CMD_Flags": 8}),
    ("Command_Node4", {"CMD_Voltage": -60.001, "CMD_SyncCounter": 120, "CMD_Flags": 6}),
    ("Reference_Ch1", {"REF_Velocity": 123.4567, "REF_SyncCounter": 3}),
    ("Reference_Ch2", {"REF_Velocity": -400.0, "REF_SyncCounter": 4}),
    ("Reference_Ch3", {"REF_Velocity": 0.001, "REF_SyncCounter": 5}),
    ("Reference_Ch4", {"REF_Velocity": 400.0, "REF_SyncCounter": 240}),
    ("Truth_Node1", {"TRUTH_Velocity": 1.5, "TRUTH_Acceleration": -250.25}),
    ("Truth_Node4", {"TRUTH_Velocity": -0.0078125, "TRUTH_Acceleration": 1024.0}),
    ("Heartbeat_Node1", {"HB_State": 0}), ("Heartbeat_Node3", {"HB_State": 5}),
    ("Heartbeat_Node4", {"HB_State": 127}),
    ("StepDone", {"SD_SyncCounter": 1, "SD_Answered": 0x0F}),
    ("StepDone", {"SD_SyncCounter": 240, "SD_Answered": 0x0D}),
    ("EMCY_Node2", {"EMCY_ErrorCode": 0x8130, "EMCY_ErrorRegister": 0x11, "EMCY_Vendor": 0xDEADBEEF}),
]

HEADER = """\
# Golden vectors shared by the Python and C tests: message, frame id (hex), data (hex), signal values.
# Bytes were produced by cantools from protocol/actuator.dbc and checked by hand for the first rows;
# regenerate with: python -m protocol.make_vectors (and review the diff).
"""


def render() -> str:
    db = protocol().db
    lines = []
    for name, sig in CASES:
        m = db.get_message_by_name(name)
        data = m.encode(sig, scaling=True, strict=True)
        vals = " ".join(f"{k}={v!r}" for k, v in sig.items())
        lines.append(f"{name} {m.frame_id:03x} {data.hex()} {vals}")
    return HEADER + "\n".join(lines) + "\n"


if __name__ == "__main__":
    VECTORS_PATH.write_text(render())
    print(VECTORS_PATH)
