"""Recordings: raw .canlog, MCAP, standard CAN log formats, per-cycle extraction, provenance."""
