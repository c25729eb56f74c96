"""Recordings: the raw .canlog, the MCAP file, per-cycle extraction, provenance."""
