#!/usr/bin/env bash
# The whole `onepix simulate` process at 1024² (full differential, 2,097,152 patterns, fast
# fidelity, all six output files written and fsynced) against one f32 FWHT of 2^20 timed by the
# same binary in the same run. Prints medians and the ratio.
#   scripts/bench-simulate.sh [SIZE] [RUNS]
set -euo pipefail
cd "$(dirname "$0")/.."
size=${1:-1024}
runs=${2:-7}
cargo build --release -q -p onepix
bin=target/release/onepix
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
fwht=$("$bin" bench fwht --log2 20 --precision f32 --json | python3 -c 'import json,sys; print(json.load(sys.stdin)["median_s"])')
times=()
for _ in $(seq "$runs"); do
  start=$(date +%s.%N)
  "$bin" simulate --size "$size" --out "$out" > /dev/null
  end=$(date +%s.%N)
  times+=("$(python3 -c "print($end - $start)")")
done
python3 - "$fwht" "${times[@]}" <<'PY'
import statistics, sys
fwht = float(sys.argv[1]); t = sorted(map(float, sys.argv[2:]))
m = statistics.median(t)
print(f"fwht f32 2^20 (same binary): {fwht*1e3:.3f} ms")
print(f"onepix simulate process: median {m*1e3:.1f} ms over {len(t)} runs (min {t[0]*1e3:.1f}, max {t[-1]*1e3:.1f})")
print(f"ratio process / fwht: {m/fwht:.0f}x")
PY
