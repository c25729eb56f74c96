#!/usr/bin/env bash
# All tests: set up, lint, C unit tests, Python unit + simulation tiers natively, then the HIL
# tier over real vcan (natively when this kernel has SocketCAN, else inside the VM of docs/reference.md §7).
set -uo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
scripts/setup.sh || { echo "setup failed"; exit 1; }
failed=()
step() {
  echo; echo "== $*"
  "$@" || failed+=("$*")
}
step ruff check .
step "$PY" -m mypy
step clang-format --dry-run --Werror controller_c/src/*.[ch] controller_c/tests/*.c controller_c/tools/*.c controller_c/bench/*.c
step ctest --test-dir build/controller_c --output-on-failure
step "$PY" -m pytest -m "unit or sim" -p no:cacheprovider
export RIG_REQUIRE_HIL=1  # the HIL tier must not skip here: no vcan is a failure
if "$PY" -c 'import socket; socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)' 2>/dev/null; then
  step "$PY" -m pytest tests/hil -p no:cacheprovider
else
  step "$PY" -m rig.bus.vm --timeout-s 1500 -- "$PY" -m pytest tests/hil -p no:cacheprovider
fi
echo
if [ ${#failed[@]} -gt 0 ]; then
  echo "FAILED steps:"; printf '  %s\n' "${failed[@]}"; exit 1
fi
echo "all test steps passed"
