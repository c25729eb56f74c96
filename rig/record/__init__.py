"""Bus recordings: raw .canlog, MCAP and the standard CAN log formats (python-can)."""
