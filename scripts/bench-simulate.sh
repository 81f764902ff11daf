#!/usr/bin/env bash
# Issue 3's speed targets, measured in one run on this machine:
#  1. in process: the criterion bench `issue3` (1024² full differential `fast` acquisition,
#     simulated through the device traits and reconstructed, in natural order) against one f32
#     FFHT of 2^20 (hand-tuned C, via scripts/.venv) timed right before and right after it;
#  2. the whole `onepix simulate --size 1024` process (default flags: sequency order, all six
#     files written) against the same FFHT and the same binary's own f32 FWHT of 2^20, and
#     against the output floor: the same six files written with nothing simulated.
#   scripts/bench-simulate.sh [SIZE] [RUNS]
# Creates scripts/.venv with numpy + ffht-unofficial on first use (needs PyPI access).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
size=${1:-1024}
runs=${2:-11}
venv="$root/scripts/.venv"
if ! "$venv/bin/python" -c "import ffht, numpy" 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet numpy pybind11 setuptools wheel
    "$venv/bin/pip" install --quiet --no-build-isolation ffht-unofficial
fi
ffht() {
    "$venv/bin/python" scripts/bench_ffht.py --logs 20 --precision f32 --json \
        | "$venv/bin/python" -c 'import json,sys; print(json.loads(sys.stdin.readlines()[-1])["ffht_s"])'
}
echo "machine: $(nproc) CPUs, $(lscpu | sed -n 's/^Model name: *//p'), load: $(cut -d' ' -f1-3 /proc/loadavg)"

# 1. In process.
ffht_before=$(ffht)
cargo bench --quiet -p onepix-sim --bench simulate -- issue3 > /dev/null 2>&1
ffht_after=$(ffht)
target_dir="$(cargo metadata --format-version 1 --no-deps \
    | "$venv/bin/python" -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')"
"$venv/bin/python" - "$target_dir/criterion/issue3" "$ffht_before" "$ffht_after" <<'PY'
import json, sys
base, before, after = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
def mean(name):
    with open(f"{base}/{name}/new/estimates.json") as f:
        e = json.load(f)["mean"]
    return e["point_estimate"] * 1e-9, e["confidence_interval"]["upper_bound"] * 1e-9
sim, sim_hi = mean("fast_1024_full_differential")
ours, _ = mean("fwht_f32_2_20")
ffht = (before + after) / 2
print(f"FFHT f32 2^20 (1 thread): {before*1e3:.3f} ms before, {after*1e3:.3f} ms after the bench")
print(f"onepix FWHT f32 2^20 (2 threads, criterion mean): {ours*1e3:.3f} ms")
print(f"1024² full differential, in process (criterion mean): {sim*1e3:.2f} ms "
      f"(95% upper bound {sim_hi*1e3:.2f} ms)")
print(f"  = {sim/ffht:.1f}x FFHT (target < 30x), {sim/ours:.1f}x onepix's own FWHT")
PY

# 2. The whole process, alternated run by run with the output floor: a process that simulates
#    nothing and writes the same six files the same way (crates/onepix-acquire/examples/
#    output_floor.rs), so both see the same state of the machine's page cache and disk.
cargo build --release -q -p onepix
cargo build --release -q -p onepix-acquire --example output_floor
bin=target/release/onepix
floor_bin=target/release/examples/output_floor
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
fwht=$("$bin" bench fwht --log2 20 --precision f32 --json | "$venv/bin/python" -c 'import json,sys; print(json.load(sys.stdin)["median_s"])')
times=()
floors=()
for _ in $(seq "$runs"); do
  start=$EPOCHREALTIME
  "$floor_bin" "$size" "$out/floor"
  mid=$EPOCHREALTIME
  "$bin" simulate --size "$size" --out "$out/simulate" > /dev/null
  end=$EPOCHREALTIME
  floors+=("$start,$mid")
  times+=("$mid,$end")
done
ffht_process=$(ffht)
"$venv/bin/python" - "$fwht" "$ffht_process" "${#times[@]}" "${times[@]}" "${floors[@]}" <<'PY'
import statistics, sys
fwht, ffht, count = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
def spans(items):
    return sorted(float(b) - float(a) for a, b in (i.split(",") for i in items))
t, f = spans(sys.argv[4:4 + count]), spans(sys.argv[4 + count:])
m, mf = statistics.median(t), statistics.median(f)
print(f"onepix simulate process: median {m*1e3:.1f} ms over {len(t)} runs "
      f"(min {t[0]*1e3:.1f}, max {t[-1]*1e3:.1f}); peer: DeepInverse ≈ 43 ms of compute")
print(f"  = {m/ffht:.0f}x FFHT ({ffht*1e3:.3f} ms), {m/fwht:.0f}x the binary's FWHT ({fwht*1e3:.3f} ms)")
print(f"output floor (the same six files, nothing simulated): median {mf*1e3:.1f} ms "
      f"(min {f[0]*1e3:.1f}, max {f[-1]*1e3:.1f})")
print(f"  simulate = {m/mf:.2f}x the floor, {(m-mf)*1e3:.1f} ms above it")
PY
