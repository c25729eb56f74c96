"""`rig sweep --emit-case N`: case N as a scenario file that `rig run` accepts.

The base scenario document with the case's plant and profile overrides written into its tables;
controller overrides go into a controller INI beside it (ctrlconfig.dumps: exactly the config the
case ran with). Relative paths are rewritten for the new location.
"""

from __future__ import annotations

import copy
import math
import os
from pathlib import Path
from typing import Any

from plant_py.config import read_scenario_toml
from rig.inputs import ctrlconfig
from rig.sweep.evaluate import _groups, _split, apply_platform, apply_profile, controller_for, platform_over
from rig.sweep.spec import Sweep


def _val(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_val(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")


def dumps_toml(doc: dict[str, Any]) -> str:
    """A small TOML writer for scenario documents (scalars, arrays, tables, arrays of tables)."""
    lines: list[str] = []

    def table(d: dict[str, Any], prefix: str) -> None:
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and
                   not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
        if prefix and (scalars or not d):
            lines.append(f"\n[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {_val(v)}")
        for k, v in d.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                table(v, name)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                for x in v:
                    lines.append(f"\n[[{name}]]")
                    for kk, vv in x.items():
                        lines.append(f"{kk} = {_val(vv)}")

    table(doc, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def case_document(sw: Sweep, n: int, dest: Path) -> tuple[dict[str, Any], str | None]:
    """(scenario document for case n written at ``dest``, controller INI text or None)."""
    over = sw.case(n)
    p_over, c_over, r_over = _groups(over)
    doc = read_scenario_toml(sw.base)
    doc = apply_platform(doc, platform_over(over)) if "platform" in doc else apply_profile(doc, r_over)
    doc = copy.deepcopy(doc)
    base_dir = sw.base.parent
    rel = os.path.relpath  # paths in the emitted file are relative to its own folder

    def move(p: str) -> str:
        return rel((base_dir / p).resolve(), dest.parent.resolve())

    doc["controller"] = move(str(doc["controller"]))
    prof = doc.get("profile", {})
    for t in [prof, *[v for v in prof.values() if isinstance(v, dict)]]:
        if "file" in t:
            t["file"] = move(str(t["file"]))
    plant = doc.setdefault("plant", {})
    for k, v in sorted(p_over.items(), key=lambda kv: (kv[0].count("."), kv[0])):
        _, ch, name = _split(k)
        if ch is None:
            plant[name] = v
            for c in range(1, 5):  # an all-channel value replaces per-channel ones, as in the sweep
                sub = plant.get(f"ch{c}")
                if isinstance(sub, dict):
                    sub.pop(name, None)
        else:
            plant.setdefault(f"ch{ch}", {})[name] = v
    ini = None
    if c_over:
        base_ctrl = ctrlconfig.load((base_dir / str(read_scenario_toml(sw.base)["controller"])).resolve())
        cfg = controller_for(base_ctrl, str(sw.path.parent.resolve()), c_over, sw.fingerprint)
        ini = f"# rig sweep {sw.path} --emit-case {n}: controller of the case\n" + ctrlconfig.dumps(cfg)
        doc["controller"] = dest.with_suffix(".ini").name
    doc["name"] = f"{sw.name}_case{n}"
    desc = ", ".join(f"{k} = {v!r}" for k, v in over.items())
    doc["description"] = f"sweep {sw.name} case {n}: {desc}"
    doc.pop("memo_case", None)  # the overrides leave the memo's row
    order = ["name", "description", "mode", "duration_s", "controller"]
    return {**{k: doc[k] for k in order if k in doc}, **{k: v for k, v in doc.items() if k not in order}}, ini


def emit_case(sw: Sweep, n: int, dest: Path) -> list[Path]:
    doc, ini = case_document(sw, n, dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    written = []
    if ini is not None:
        dest.with_suffix(".ini").write_text(ini)
        written.append(dest.with_suffix(".ini"))
    dest.write_text(f"# rig sweep {sw.path} --emit-case {n}\n" + dumps_toml(doc))
    written.insert(0, dest)
    return written
