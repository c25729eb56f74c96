"""A suite: the scenario files of one `rig run`, loaded and checked before anything runs."""

from __future__ import annotations

from pathlib import Path

from rig.errors import ConfigError
from rig.inputs.case import Case, load_case
from rig.paths import ACCEPTANCE


def acceptance_set(path: Path = ACCEPTANCE) -> list[Path]:
    """Scenario files listed in scenarios/acceptance.txt (one per line, '#' comments)."""
    out = []
    for lineno, ln in enumerate(path.read_text().splitlines(), start=1):
        ln = ln.split("#", 1)[0].strip()
        if ln:
            p = (path.parent / ln).resolve()
            if not p.exists():
                raise ConfigError(f"{path}:{lineno}: listed scenario {ln} does not exist")
            out.append(p)
    return out


def load_suite(files: list[Path]) -> list[Case]:
    """Every case of the suite, parsed and checked (ConfigError naming file and key at the first bad one)."""
    cases = []
    for f in files:
        if not f.exists():
            raise ConfigError(f"{f}: no such scenario file")
        cases.append(load_case(f))
    return cases
