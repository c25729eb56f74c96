"""Mutation testing (not CI, not test.sh): the share of small plausible bugs that the fast tiers
catch, per module, as a measured figure (docs/testing.md "Mutation testing").

    python3 scripts/mutation.py py     # mutmut over the Python modules of [tool.mutmut] (pyproject.toml)
    python3 scripts/mutation.py c      # the project's own C runner over C_FILES below
    python3 scripts/mutation.py c --file controller_c/src/e2e.c --list   # the mutants only

Both work in scratch copies under build/mutation/ (the work tree and its build/controller_c are
never touched) and print, per module, killed / total and the score killed / (total - listed
equivalent). Equivalent mutants, each with its reason, are listed in tests/mutation/equivalent.txt;
a survivor that is not listed there is printed, so a new one is seen. Run it with nice (it takes
tens of minutes on two cores) and never two runs at once.

The C runner applies a fixed list of operators (relational flip, +1 on an integer constant and -1
too where it is a bound, a dropped ``case`` label, a dropped ``else`` branch, the first two
arguments of a call swapped, && <-> ||), one at a time, rebuilds the scratch build (ninja: only
what the file is part of), and runs its ctest entries, then (if they pass) the unit tests listed
for the file in C_FILES. A mutant that does not compile is not counted (it is no bug a test could
catch); a test run past its timeout counts killed.
"""

from __future__ import annotations

import argparse
import dataclasses
import fnmatch
import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SCRATCH = REPO / "build" / "mutation"
EQUIVALENT = REPO / "tests" / "mutation" / "equivalent.txt"

# file -> (ctest names, the unit tests that run its code): the fast tiers that matter for it
C_FILES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "controller_c/src/supervise.c": (("supervise",), (
        "tests/unit/test_lockstep_restart.py", "tests/unit/test_controller_cli.py",
        "tests/unit/test_step_done_controller.py")),
    "controller_c/src/canopen/cia402.c": (("canopen",), ("tests/unit/test_cia402_fakecan.py",)),
    "controller_c/src/canopen/co_master.c": (("canopen",), ("tests/unit/test_cia402_fakecan.py",)),
    "controller_c/tools/gw.c": (("gateway", "gw_config"), ("tests/unit/test_bench_gateway.py",)),
    "controller_c/src/e2e.c": (("e2e",), ("tests/unit/test_e2e.py",)),
    # the emulator's C loop: its C unit test, then the Python tests that run it (latch, load refusal,
    # frame-for-frame equality with the Python path)
    "plant_c/plant_loop.c": (("plant_loop",), ("tests/unit/test_latch.py", "tests/sim/test_platform_load.py",
                                                "tests/sim/test_plant_core.py")),
}
# ctest name -> its program: before the ctest entries run only these are rebuilt (the unit tests'
# c_build fixture then builds everything, so no program runs a stale mutant)
C_TEST_TARGETS = {"supervise": "test_supervise", "canopen": "test_canopen", "gateway": "test_gateway",
                  "gw_config": "test_gw_config", "e2e": "test_e2e", "plant_loop": "test_plant_loop"}
CTEST_TIMEOUT_S = 60  # whole ctest call; each test program is given CTEST_TIMEOUT_S / 2 (--timeout)
PYTEST_TIMEOUT_S = 300


def _equivalents() -> dict[str, str]:
    """mutant id -> reason, from tests/mutation/equivalent.txt (``id  # reason`` lines)."""
    out: dict[str, str] = {}
    if EQUIVALENT.exists():
        for line in EQUIVALENT.read_text().splitlines():
            line = line.strip()
            if line and not line.startswith("#"):
                ident, _, why = line.partition("#")
                out[ident.strip()] = why.strip()
    return out


def _copy_tree(dst: Path) -> None:
    """The tracked files of the work tree (as they are now, edits included) into dst."""
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, check=True, capture_output=True).stdout
    for rel in files.decode().split("\0"):
        if rel and (REPO / rel).is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            # copy, not copy2: a copy must look newer than anything an earlier run left in the
            # scratch build (else ninja keeps an object compiled from that run's last mutant)
            shutil.copy(REPO / rel, dst / rel)


def _table(title: str, rows: dict[str, Counter[str]], eq: dict[str, str],
           survivors: dict[str, list[str]]) -> int:
    """Print killed / total and the score per module; returns the number of unexplained survivors."""
    print(f"\n{title}")
    print(f"{'module':40} {'checked':>7} {'killed':>6} {'equiv':>5} {'survived':>8} {'score':>7} "
          f"{'unchecked':>9}")
    tot: Counter[str] = Counter()
    unexplained = 0
    for mod in sorted(rows):
        c = rows[mod]
        n_eq = sum(1 for s in survivors.get(mod, []) if s in eq)
        n = c["killed"] + c["survived"]
        shown = f"{100 * c['killed'] / (n - n_eq):6.1f}%" if n - n_eq else "    n/a"  # nothing checked
        print(f"{mod:40} {n:7d} {c['killed']:6d} {n_eq:5d} {c['survived'] - n_eq:8d} {shown} "
              f"{c['not checked']:9d}")
        tot.update(c)
        tot["equiv"] += n_eq
        unexplained += c["survived"] - n_eq
    n = tot["killed"] + tot["survived"]
    score = tot["killed"] / (n - tot["equiv"]) if n - tot["equiv"] else 1.0
    print(f"{'total':40} {n:7d} {tot['killed']:6d} {tot['equiv']:5d} {tot['survived'] - tot['equiv']:8d} "
          f"{100 * score:6.1f}% {tot['not checked']:9d}")
    if unexplained:
        print("\nsurvivors not listed in tests/mutation/equivalent.txt:")
        for mod in sorted(survivors):
            for s in survivors[mod]:
                if s not in eq:
                    print(f"  {s}")
    return unexplained


# -- Python: mutmut ---------------------------------------------------------------------------------

_MUTMUT_KILLED = {"killed", "timeout", "caught by type check", "segfault"}


def _py_module(name: str) -> str:
    """plant_py.canopen.sdo.xǁSdoServerǁhandle__mutmut_3 -> plant_py/canopen/sdo.py"""
    head = name.split(".x_")[0].split(".xǁ")[0]
    return head.replace(".", "/") + ".py"


# mutmut with one operator left out: string literals (mostly the text of error messages, which
# the tests match by their key, not word for word). Everything else is mutmut's own list.
_MUTMUT_MAIN = """
import sys
from mutmut.mutation import mutators
mutators.mutation_operators[:] = [(t, f) for t, f in mutators.mutation_operators
                                  if f is not mutators.operator_string]
from mutmut.__main__ import cli
sys.argv[0] = "mutmut"
cli()
"""


def _mutmut_results(work: Path, env: dict[str, str]) -> list[tuple[str, str]]:
    res = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=work, env=env,
                         capture_output=True, text=True, check=True).stdout
    out = []
    for line in res.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep:
            out.append((name, status))
    return out


def run_py(max_children: int, resume: bool, patterns: list[str], max_minutes: float,
           survivors_only: bool, only: bool = False, report: bool = False) -> int:
    work = SCRATCH / "py"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    bd = REPO / "build" / "controller_c"
    env.update(ACTUATOR_BUILD_DIR=str(bd), ACTUATOR_LAW_LIB=str(bd / "libactuator_law.so"))
    if survivors_only:  # the last run's survivors again, against the tests as they are now
        if not (work / "mutants").exists():
            raise SystemExit("mutation py --survivors: no earlier run in build/mutation/py")
        # the survivors, and what a stopped run had not run yet
        names = [n for n, st in _mutmut_results(work, env) if st in ("survived", "no tests", "not checked")]
        if not names and not patterns:
            print("no survivors to run again")
        for dst in (work / "tests", work / "mutants" / "tests"):
            shutil.rmtree(dst)
            shutil.copytree(REPO / "tests", dst)
        # a source file changed since (a merge): mutmut makes its mutants anew, and they run too when
        # named by a pattern (e.g. 'rig.sweep.evaluate.*')
        changed: list[str] = []  # dotted module names
        for top in ("plant_py", "rig", "protocol"):
            for src in (REPO / top).rglob("*.py"):
                dst = work / src.relative_to(REPO)
                if not dst.exists() or dst.read_bytes() != src.read_bytes():
                    print(f"changed since the run: {src.relative_to(REPO)}")
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy(src, dst)
                    changed.append(".".join(src.relative_to(REPO).with_suffix("").parts))
        # the other tracked files the tests read (scenarios/, platform/, pyproject.toml, ...) as they
        # are now, in the work tree and in mutmut's copy (a test reading a stale scenario fails the
        # stats run)
        files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, check=True, capture_output=True).stdout
        for rel in files.decode().split("\0"):
            if not rel or rel.split("/")[0] in ("plant_py", "rig", "protocol", "tests"):
                continue
            src = REPO / rel
            for dst in (work / rel, work / "mutants" / rel):
                if src.is_file() and dst.parent.is_dir() and (not dst.exists()
                                                              or dst.read_bytes() != src.read_bytes()):
                    shutil.copy(src, dst)
        # mutmut finds the new tests itself and maps them to the functions they reach
        if only:  # --only: of those, the ones the patterns name (a module at a time)
            names = [n for n in names if any(fnmatch.fnmatchcase(n, pat) for pat in patterns)]
            # a changed module's mutants are made anew (the last results do not list them all): the
            # patterns' changed modules run whole
            names += [f"{m}.*" for m in changed
                      if any(fnmatch.fnmatchcase(f"{m}.x_", pat) for pat in patterns)]
            patterns = []
            if not names:  # mutmut given no names would run every mutant
                print("nothing of the patterns to run again (no survivors, no changed module)")
                return 0
        patterns = names + patterns
    elif not (resume and (work / "mutants").exists()):
        _copy_tree(work)
        (work / "mutants").mkdir()
        # the C build the tests load (libactuator_*.so, the controller binary) is the work tree's
        (work / "build").symlink_to(REPO / "build")
        (work / "mutants" / "build").symlink_to(REPO / "build")
    t0 = time.monotonic()
    cmd = [sys.executable, "-c", _MUTMUT_MAIN, "run", "--max-children", str(max_children), *patterns]
    if report:  # the last run's results only
        cmd = [sys.executable, "-c", "pass"]
    with (work / "mutmut-run.log").open("w") as log:
        proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)  # its own group: a stop ends its workers too
        try:
            rc: int | str = proc.wait(timeout=max_minutes * 60 if max_minutes else None)
        except subprocess.TimeoutExpired:  # the mutants not run yet are reported as not checked
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait()
            rc = f"stopped after {max_minutes} min"
    wall_s = time.monotonic() - t0
    rows: dict[str, Counter[str]] = defaultdict(Counter)
    survivors: dict[str, list[str]] = defaultdict(list)
    other: Counter[str] = Counter()
    for name, status in _mutmut_results(work, env):
        mod = _py_module(name)
        if status in _MUTMUT_KILLED:
            rows[mod]["killed"] += 1
        elif status == "survived":
            rows[mod]["survived"] += 1
            survivors[mod].append(name)
        elif status == "not checked":  # not run (yet): reported, not scored
            other[status] += 1
            rows[mod]["not checked"] += 1
        else:  # no tests (no selected test reaches it), suspicious, ...: a survivor
            other[status] += 1
            rows[mod]["survived"] += 1
            survivors[mod].append(name)
    print(f"mutmut run: exit {rc}, {wall_s:.0f} s wall")
    if other:
        print("other statuses (not checked: not run, not scored; no tests: survivors): "
              + ", ".join(f"{k} {v}" for k, v in sorted(other.items())))
    return _table("Python (mutmut)", rows, _equivalents(), survivors)


# -- C: the project's own runner --------------------------------------------------------------------

@dataclass(frozen=True)
class Mutant:
    file: str
    line: int
    op: str
    start: int  # byte offsets in the file's text
    end: int
    repl: str
    nth: int = 1  # the nth mutant of this operator on this line (left to right)

    @property
    def ident(self) -> str:
        return f"{self.file}:{self.line}:{self.op}" + (f"@{self.nth}" if self.nth > 1 else "")


_REL_FLIP = {"<": "<=", "<=": "<", ">": ">=", ">=": ">", "==": "!=", "!=": "=="}


def _code_mask(src: str) -> list[bool]:
    """True where src is code: not a comment, a string or char literal, or a preprocessor line."""
    mask = [True] * len(src)
    i, n = 0, len(src)
    at_line_start = True
    while i < n:
        c = src[i]
        if at_line_start and src[i:].lstrip(" \t").startswith("#"):
            j = i
            while j < n and not (src[j] == "\n" and src[j - 1] != "\\"):
                j += 1
            mask[i:j] = [False] * (j - i)
            i = j
            continue
        at_line_start = c == "\n" or (at_line_start and c in " \t")
        if src.startswith("/*", i):
            j = src.find("*/", i + 2) + 2
            mask[i:j] = [False] * (j - i)
            i = j
        elif src.startswith("//", i):
            j = src.find("\n", i)
            mask[i:j] = [False] * (j - i)
            i = j
        elif c in "\"'":
            j = i + 1
            while src[j] != c:
                j += 2 if src[j] == "\\" else 1
            mask[i:j + 1] = [False] * (j + 1 - i)
            i = j + 1
        else:
            i += 1
    return mask


def _matching(src: str, i: int, open_: str, close: str) -> int:
    """Index just past the bracket that closes the one at src[i]."""
    depth = 0
    for j in range(i, len(src)):
        if src[j] == open_:
            depth += 1
        elif src[j] == close:
            depth -= 1
            if depth == 0:
                return j + 1
    raise ValueError("unbalanced")


def _split_args(s: str) -> list[tuple[int, int]]:
    """(start, end) of each top-level comma-separated argument in s (the text between parentheses)."""
    out, depth, start = [], 0, 0
    for j, ch in enumerate(s):
        if ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append((start, j))
            start = j + 1
    out.append((start, len(s)))
    return out


_KEYWORDS = {"if", "while", "for", "switch", "return", "sizeof", "defined"}
_SYMMETRIC = {"strcmp", "strncmp", "memcmp"}  # compared == 0 / != 0, the argument order is no matter


def c_mutants(rel: str) -> list[Mutant]:
    src = (REPO / rel).read_text()
    mask = _code_mask(src)
    out: list[Mutant] = []

    def add(op: str, start: int, end: int, repl: str) -> None:
        out.append(Mutant(rel, src.count("\n", 0, start) + 1, op, start, end, repl))

    for m in re.finditer(r"(?<![<>=!\-])(<=|>=|==|!=|<|>)(?![<>=])", src):
        if mask[m.start()]:
            add(f"rel {m.group(1)}->{_REL_FLIP[m.group(1)]}", m.start(), m.end(), _REL_FLIP[m.group(1)])
    for m in re.finditer(r"&&|\|\|", src):
        if mask[m.start()]:
            add(f"logic {m.group()}", m.start(), m.end(), "||" if m.group() == "&&" else "&&")
    for m in re.finditer(r"(?<![\w.])(0[xX][0-9a-fA-F]+|\d+)([uUlL]*)(?![\w.])", src):
        if not mask[m.start()]:
            continue
        v = int(m.group(1), 0)
        fmt = (lambda x: f"0x{x:X}") if m.group(1)[:2].lower() == "0x" else str
        # +1 on every constant; -1 too where it is a bound (beside a relational operator)
        around = src[max(0, m.start() - 4):m.start()].rstrip() + "|" + src[m.end():m.end() + 4].lstrip()
        bound = re.search(r"(?<![<>])[<>]=?\|", around) or re.search(r"\|[<>](?![<>])", around)
        for d in (1, -1) if bound else (1,):
            if v + d >= 0:
                add(f"const {m.group(1)}{'+' if d > 0 else '-'}1", m.start(1), m.end(1), fmt(v + d))
    for m in re.finditer(r"^[ \t]*case\b[^:\n]*:[ \t]*\n", src, re.M):
        if mask[m.start() + len(m.group()) - len(m.group().lstrip())]:
            add(f"drop {m.group().strip()}", m.start(), m.end(), "")
    for m in re.finditer(r"\belse\b", src):
        if not mask[m.start()]:
            continue
        j = m.end()
        while src[j] in " \t\n":
            j += 1
        if src.startswith("if", j):
            continue  # else if: the relational and constant mutants cover it
        end = _matching(src, j, "{", "}") if src[j] == "{" else src.index(";", j) + 1
        pre = m.start()
        while src[pre - 1] in " \t\n":
            pre -= 1
        add("drop else", pre, end, "")
    for m in re.finditer(r"\b([A-Za-z_]\w*)\s*\(", src):
        if not mask[m.start()] or m.group(1) in _KEYWORDS:
            continue
        open_i = m.end() - 1
        try:
            close_i = _matching(src, open_i, "(", ")")
        except ValueError:
            continue
        inner = src[open_i + 1:close_i - 1]
        args = _split_args(inner)
        if len(args) < 2:
            continue
        (a0, a1), (b0, b1) = args[0], args[1]
        x, y = inner[a0:a1].strip(), inner[b0:b1].strip()
        if not x or not y or x == y or "{" in inner or re.fullmatch(r"[\d.xXa-fA-FuUlL]+", x) or \
                re.fullmatch(r"[\d.xXa-fA-FuUlL]+", y):
            continue  # a literal swapped with a name is mostly no C that compiles
        # a definition's parameter list is no call: skip when a type is declared in it
        before = src[:m.start()].rstrip()
        if re.search(r"(\bvoid|\bint|\bunsigned|_t|\bchar|\bdouble|\bstatic|\bconst|\*)$", before) or \
                re.match(r"(const\s+)?\w+(\s+\*?|\s*\*\s*)\w+$", x):
            continue
        if m.group(1) in _SYMMETRIC and re.match(r"\s*[=!]=\s*0\b", src[close_i:]):
            continue  # strcmp(a, b) == 0 is strcmp(b, a) == 0: no bug
        new = inner[:a0] + " " + y + "," + " " + x + inner[b1:]
        add(f"swap args of {m.group(1)}", open_i + 1, close_i - 1, new)
    # the same operator twice on a line: the second is "...@2" (left to right)
    out.sort(key=lambda mu: mu.start)
    seen: Counter[tuple[int, str]] = Counter()
    for k, mu in enumerate(out):
        seen[(mu.line, mu.op)] += 1
        out[k] = dataclasses.replace(mu, nth=seen[(mu.line, mu.op)])
    return out


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout_s: float) -> int:
    """cmd's exit status, or -1 past timeout_s; a command past it is ended with everything it
    started (a mutant's endless loop in a test program under ctest too)."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return -1


def _c_setup(tree: Path, build: Path, env: dict[str, str]) -> None:
    _copy_tree(tree)
    subprocess.run(["cmake", "-S", str(tree / "controller_c"), "-B", str(build), "-G", "Ninja",
                    "-DCMAKE_BUILD_TYPE=Release"], check=True, capture_output=True, env=env)
    subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True, env=env)
    if _run(["ctest"], build, env, CTEST_TIMEOUT_S) != 0:
        raise SystemExit("mutation c: ctest fails on the unmutated scratch copy")


def c_verdict(mu: Mutant, tree: Path, build: Path, env: dict[str, str]) -> str:
    """killed / survived / no-build for one mutant (the file is restored afterwards)."""
    path = tree / mu.file
    orig = path.read_text()
    path.write_text(orig[:mu.start] + mu.repl + orig[mu.end:])
    try:
        ctests, units = C_FILES[mu.file]
        # one compile job: the runner's parallelism stays at 1 (a shared machine)
        targets = [C_TEST_TARGETS[t] for t in ctests]
        if _run(["cmake", "--build", str(build), "-j", "1", "--target", *targets], build, env, 300) != 0:
            return "no-build"
        ctest = ["ctest", "--timeout", str(CTEST_TIMEOUT_S // 2), "-R", "^(" + "|".join(ctests) + ")$"]
        if _run(ctest, build, env, CTEST_TIMEOUT_S) != 0:
            return "killed"
        if _run(["cmake", "--build", str(build), "-j", "1"], build, env, 300) != 0:
            return "no-build"  # compiles for its test programs, not for the others
        rc = _run([sys.executable, "-m", "pytest", *units, "-x", "-q", "-p", "no:cacheprovider"], tree, env,
                  PYTEST_TIMEOUT_S)
        return "survived" if rc == 0 else "killed"
    finally:
        path.write_text(orig)
        # the restored file must not look older than its object (ninja compares times)
        os.utime(path, None)


def _file_digest(rel: str) -> str:
    return hashlib.sha256((REPO / rel).read_bytes()).hexdigest()[:16]


def _earlier_verdicts(log_path: Path, files: list[str]) -> dict[str, str]:
    """--survivors: the last run's verdicts that still hold: mutant id -> verdict, for the files whose
    text is unchanged since (a changed file moves lines, so all of its mutants run again)."""
    if not log_path.exists():
        raise SystemExit(f"mutation c --survivors: no earlier run ({log_path})")
    digest = {f: _file_digest(f) for f in files}
    out: dict[str, str] = {}
    twice = set()
    for line in log_path.read_text().splitlines():
        d = json.loads(line)
        f = d["id"].split(":")[0]
        if d.get("digest") == digest.get(f):
            key = d["id"] + " " + d["repl"]
            if key in out:
                twice.add(key)  # (a log of before ids were unique) which one is unknown: run again
            out[key] = d["verdict"]
    return {k: v for k, v in out.items() if k not in twice}


def run_c(files: list[str], list_only: bool, log_path: Path, max_minutes: float, survivors_only: bool) -> int:
    muts = [mu for f in files for mu in c_mutants(f)]
    # a fixed shuffle: a run stopped by --max-minutes has checked an unbiased sample of every file
    random.Random(26).shuffle(muts)
    # --survivors: killed and not-compiled mutants of an unchanged file keep their verdict (a new
    # test can only kill more); the survivors run again against the tests as they are now
    earlier = _earlier_verdicts(log_path, files) if survivors_only and not list_only else {}
    digests = {f: _file_digest(f) for f in files}
    if list_only:
        for mu in muts:
            print(mu.ident, repr(mu.repl[:60]))
        print(f"{len(muts)} mutants")
        return 0
    tree, build = SCRATCH / "c" / "tree", SCRATCH / "c" / "build"
    env = {**os.environ, "PYTHONPATH": str(tree), "ACTUATOR_BUILD_DIR": str(build),
           "ACTUATOR_LAW_LIB": str(build / "libactuator_law.so"), "CMAKE_BUILD_PARALLEL_LEVEL": "1"}
    _c_setup(tree, build, env)
    rows: dict[str, Counter[str]] = defaultdict(Counter)
    survivors: dict[str, list[str]] = defaultdict(list)
    t0 = time.monotonic()
    kept = 0
    # the verdicts of the files not in this run stay in the log (a run of one --file at a time)
    others = [ln for ln in (log_path.read_text().splitlines() if log_path.exists() else [])
              if ln and json.loads(ln)["id"].split(":")[0] not in files]
    with log_path.open("w") as log:
        log.writelines(ln + "\n" for ln in others)
        for i, mu in enumerate(muts, 1):
            if max_minutes and time.monotonic() - t0 > 60 * max_minutes:
                for rest in muts[i - 1:]:
                    rows[rest.file]["not checked"] += 1
                print(f"stopped after {max_minutes} min: {len(muts) - i + 1} mutants not checked")
                break
            v = earlier.get(mu.ident + " " + mu.repl[:80], "survived")
            if v == "survived":
                v = c_verdict(mu, tree, build, env)
            else:
                kept += 1
            log.write(json.dumps({"id": mu.ident, "verdict": v, "repl": mu.repl[:80],
                                  "digest": digests[mu.file]}) + "\n")
            log.flush()
            if v == "no-build":
                rows[mu.file]["no-build"] += 1
                continue
            rows[mu.file][v] += 1
            if v == "survived":
                survivors[mu.file].append(mu.ident)
            print(f"[{i}/{len(muts)}] {v:8} {mu.ident}", flush=True)
    skipped = ", ".join(f"{f} {c['no-build']} / {c['not checked']}" for f, c in sorted(rows.items()))
    print(f"\nC runner: {len(muts)} mutants, {time.monotonic() - t0:.0f} s wall; not compiled / not checked "
          f"(neither scored): {skipped}")
    if survivors_only:
        print(f"--survivors: {kept} verdicts kept from the earlier run, {len(muts) - kept} mutants run")
    return _table("C (scripts/mutation.py c)", rows, _equivalents(), survivors)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("py", help="mutmut over [tool.mutmut] of pyproject.toml")
    p.add_argument("--max-children", type=int, default=2)
    p.add_argument("--resume", action="store_true", help="keep build/mutation/py/mutants (mutmut resumes)")
    p.add_argument("--max-minutes", type=float, default=0, help="stop mutmut after this long (0: no limit)")
    p.add_argument("--survivors", action="store_true",
                   help="run the last run's survivors (and what it did not check) again against the current "
                        "tests (after adding tests)")
    p.add_argument("--only", action="store_true",
                   help="with --survivors: only the survivors and unchecked mutants the patterns match")
    p.add_argument("--report", action="store_true", help="print the last run's table, run nothing")
    p.add_argument("patterns", nargs="*", help="only these mutants (mutmut's globs, e.g. 'plant_py.*')")
    c = sub.add_parser("c", help="the C runner over C_FILES")
    c.add_argument("--file", action="append", choices=sorted(C_FILES), help="only this file (repeatable)")
    c.add_argument("--list", action="store_true", help="list the mutants, run nothing")
    c.add_argument("--max-minutes", type=float, default=0, help="stop after this long (0: no limit)")
    c.add_argument("--survivors", action="store_true",
                   help="run only the last run's survivors again (killed verdicts of unchanged files kept)")
    a = ap.parse_args(argv)
    if a.what == "py":
        if a.report:
            a.resume = True
        survivors = a.survivors and not a.report
        unexplained = run_py(a.max_children, a.resume, a.patterns, a.max_minutes, survivors, a.only, a.report)
    else:
        SCRATCH.mkdir(parents=True, exist_ok=True)
        unexplained = run_c(a.file or list(C_FILES), a.list, SCRATCH / "c-verdicts.jsonl", a.max_minutes,
                            a.survivors)
    return 1 if unexplained else 0


if __name__ == "__main__":
    sys.exit(main())
