#!/usr/bin/env bash
# Benchmark peer single-pixel tools (SPyRiT, DeepInverse) on CPU.
# Creates scripts/.venv-peers (git-ignored) on first run; torch comes from plain PyPI.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="$here/.venv-peers"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --upgrade pip
    "$venv/bin/pip" install torch
    "$venv/bin/pip" install spyrit deepinv numpy
fi
exec "$venv/bin/python" "$here/bench_peers.py" "$@"
