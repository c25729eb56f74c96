"""The control law in Python: the reference implementation (pylaw) and the C law through ctypes (claw)."""
