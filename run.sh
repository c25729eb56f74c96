#!/usr/bin/env bash
# The main job: set up, then run the default acceptance set over SocketCAN (`rig run`).
# Arguments are passed to `rig run` (e.g. ./run.sh scenarios/nominal_wr1.toml).
# On a kernel without SocketCAN, `rig run` boots the VM of docs/reference.md §7 itself and says so.
set -euo pipefail
cd "$(dirname "$0")"
scripts/setup.sh
exec "${PYTHON:-python3}" -m rig.cli run "$@"
