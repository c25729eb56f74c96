"""Scoring: the tracking measures, the memo's table, per-scenario results and their text report."""
