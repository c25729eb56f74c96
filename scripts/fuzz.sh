#!/usr/bin/env bash
# libFuzzer runs of every harness in controller_c/fuzz/ (docs/faults.md, "Fuzzing").
#   scripts/fuzz.sh              each harness for RUNS executions (default 1e7: several minutes each)
#   RUNS=20000 scripts/fuzz.sh   a short run (./test.sh does this)
# Seed corpus: the golden frames of protocol/test_vectors.txt and hand_vectors.txt (as fuzz_frames
# records), the shipped controller configs and controller_c/fuzz/regress/ (inputs that once crashed a
# harness). A crash's input is written to build/<harness>-crash-*. Exit status non-zero on any crash.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
RUNS=${RUNS:-10000000}
B=build/controller_c-fuzz
if [ ! -f "$B/build.ninja" ]; then
  CC=clang cmake -S controller_c -B "$B" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DACTUATOR_FUZZ=ON >/dev/null
fi
cmake --build "$B" --target fuzz_frames fuzz_config fuzz_sdo | tail -n 1
corpus=build/fuzz-corpus
mkdir -p "$corpus/frames" "$corpus/config" "$corpus/sdo"
cp controller_c/config/*.ini "$corpus/config/"
cp controller_c/fuzz/regress/sdo/* "$corpus/sdo/"  # inputs that once crashed a harness, kept as seeds
"$PY" - "$corpus/frames" <<'PYEOF'
import sys
from pathlib import Path
kinds = {"NMT": 0, "SYNC": 1, "EMCY": 2, "Feedback": 3, "Command": 4, "Truth": 5, "Reference": 6, "Heartbeat": 7}
out = Path(sys.argv[1])
recs = []
for f in ("protocol/test_vectors.txt", "protocol/hand_vectors.txt"):
    for line in Path(f).read_text().splitlines():
        parts = line.split()
        if not parts or line.startswith("#") or len(parts) < 3:
            continue
        kind = next((v for k, v in kinds.items() if parts[0].startswith(k)), None)
        if kind is None:
            continue
        data = bytes.fromhex(parts[2]) if all(c in "0123456789abcdefABCDEF" for c in parts[2]) else b""
        recs.append(bytes([kind, len(data)]) + data.ljust(8, b"\0")[:8])
# an E2E-protected Feedback of node 2 (fuzz_frames kind 9; tests/unit/test_e2e.py's hand vector)
recs.append(bytes([9, 8]) + bytes.fromhex("e803000000000742"))
for i, r in enumerate(recs):
    (out / f"v{i:03d}").write_bytes(r + bytes([8, 0]) + b"\0" * 8)  # the frame, then a cycle end
(out / "all").write_bytes(b"".join(r + bytes([8, 0]) + b"\0" * 8 for r in recs))
PYEOF
# fuzz_sdo: 9-byte records (length, 8 bytes): a segmented write of ch2.kp and its commit, an upload
"$PY" - "$corpus/sdo" <<'PYEOF'
import struct, sys
from pathlib import Path
out = Path(sys.argv[1])
kp = struct.pack("<d", 3.0)
reqs = [b"\x21\x02\x21\x01\x08\x00\x00\x00", b"\x00" + kp[:7], b"\x1d" + kp[7:] + bytes(6),
        b"\x2f\x02\x21\x10\x01\x00\x00\x00", b"\x40\x02\x21\x01\x00\x00\x00\x00", b"\x60" + bytes(7)]
(out / "write_commit_read").write_bytes(b"".join(bytes([9 if i == 3 else 8]) + r for i, r in enumerate(reqs)))
PYEOF
rc=0
for h in fuzz_frames fuzz_config fuzz_sdo; do
  dir="$corpus/${h#fuzz_}"
  echo "== $h: $RUNS runs, seeds in $dir"
  log="build/$h.log"
  if ! "$B/$h" -runs="$RUNS" -max_len=4096 -print_final_stats=1 -artifact_prefix="build/$h-" "$dir" >"$log" 2>&1; then
    echo "$h: CRASH (see $log)"; tail -n 30 "$log"; rc=1; continue
  fi
  grep -E "DONE|stat::number_of_executed_units|stat::peak_rss_mb" "$log" | sed "s/^/  /"
done
exit $rc
