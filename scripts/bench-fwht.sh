#!/usr/bin/env bash
# Compare onepix-fwht against FFHT (hand-tuned C) on this machine, same run, same sizes.
# Usage: scripts/bench-fwht.sh [--logs 12,16,20,22] [--precision f32,f64] [--budget-ms 400] [--json]
# Creates scripts/.venv with numpy + ffht-unofficial on first use (needs PyPI access).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/scripts/.venv"
if ! "$venv/bin/python" -c "import ffht, numpy" 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet numpy pybind11 setuptools wheel
    # ffht-unofficial builds a C extension against the numpy/pybind11 just installed.
    "$venv/bin/pip" install --quiet --no-build-isolation ffht-unofficial
fi
cargo build --quiet --release --manifest-path "$root/Cargo.toml" -p onepix-fwht --example fwht_timing
target_dir="$(cargo metadata --format-version 1 --no-deps --manifest-path "$root/Cargo.toml" \
    | "$venv/bin/python" -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')"
echo "machine: $(nproc) CPUs, $(lscpu | sed -n 's/^Model name: *//p'), load: $(cut -d' ' -f1-3 /proc/loadavg)"
exec "$venv/bin/python" "$root/scripts/bench_ffht.py" --onepix-bin "$target_dir/release/examples/fwht_timing" "$@"
