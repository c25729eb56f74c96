"""The latency chain of a run (summary.json's ``latency``, rig.score.latency) as an HTML table."""

from __future__ import annotations

import html
from typing import Any


def _ms(d: dict[str, Any] | None) -> str:
    if not d or d.get("p50") is None:
        return "<td>n/a</td><td>n/a</td><td>n/a</td>"
    return "".join(f"<td>{d[k] / 1000:.2f}</td>" for k in ("p50", "p99", "max"))


def latency_table(lat: dict[str, Any] | None) -> str:
    """A table per run: per channel SYNC -> feedback / command / applied (ms) and the late and missing
    counts; the SYNC period, lateness and late SYNCs below it. "" when the run has no latency."""
    if not lat:
        return ""
    head = ("<table class='latency'><tr><th rowspan='2'>ch</th><th colspan='3'>SYNC &rarr; feedback ms</th>"
            "<th colspan='3'>SYNC &rarr; command ms</th><th colspan='3'>SYNC &rarr; applied ms</th>"
            "<th colspan='2'>feedback</th><th colspan='2'>command</th></tr><tr>"
            + "<th>p50</th><th>p99</th><th>max</th>" * 3 + "<th>late</th><th>missing</th>" * 2 + "</tr>")
    rows = [f"<tr><td>{c['channel']}</td>{_ms(c['sync_to_feedback_us'])}{_ms(c['sync_to_command_us'])}"
            f"{_ms(c['sync_to_applied_us'])}<td>{c['feedback_late']}</td><td>{c['feedback_missing']}</td>"
            f"<td>{c['command_late']}</td><td>{c['command_missing']}</td></tr>"
            for c in lat.get("channels", [])]
    notes = [f"SYNC period ms p50/p99/max: {_plain(lat.get('sync_period_us'))}",
             f"SYNC &rarr; last feedback: {_plain(lat.get('sync_to_last_feedback_us'))}"]
    if "sync_lateness_us" in lat:
        notes.append(f"SYNC lateness: {_plain(lat['sync_lateness_us'])}, late SYNCs {lat.get('late_syncs')}")
    ctl = lat.get("controller") or {}
    if ctl.get("overruns") is not None:
        notes.append(f"controller timer overruns {ctl['overruns']}, "
                     f"late feedback {ctl.get('late_feedback')}; "
                     f"plant missing commands {(lat.get('plant') or {}).get('missing_commands')}")
    for who, st in (lat.get("rt") or {}).items():
        if st:
            got = f"SCHED_FIFO {st.get('fifo')}" if st.get("fifo") else "normal scheduling"
            got += ", mlockall" if st.get("mlock") else ""
            got += f", CPU {st['cpu']}" if st.get("cpu", -1) >= 0 else ""
            miss = f" (could not get: {st['missing']})" if st.get("missing") else ""
            notes.append(f"{who}: {got}{miss}")
    return (head + "".join(rows) + "</table><p class='info'>"
            + "<br>".join(html.escape(n).replace("&amp;rarr;", "&rarr;") for n in notes) + "</p>")


def _plain(d: dict[str, Any] | None) -> str:
    if not d or d.get("p50") is None:
        return "n/a"
    return f"{d['p50'] / 1000:.2f}/{d['p99'] / 1000:.2f}/{d['max'] / 1000:.2f} ms"
