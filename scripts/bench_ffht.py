#!/usr/bin/env python3
"""Time FFHT (the hand-tuned C library, via `ffht.fht_`) and compare with onepix-fwht.

Measures FFHT in this process with the same method as `examples/fwht_timing.rs` (5 warm-up
calls, then repeated in-place transforms with an untimed rescale by 1/sqrt(n) after each call,
median over repeats within a time budget). With --onepix-bin, the onepix timing binary is run for
each (size, precision) right before FFHT, so both see the same machine load, and a table is
printed: size, precision, onepix 1-thread, onepix 2-thread, FFHT, ratio onepix/FFHT.
FFHT's numbers include the Python call overhead (~1 us, negligible from 2^12 up).
"""

import argparse
import json
import subprocess
import sys
import time

import numpy as np

try:
    import ffht
except ImportError:  # pragma: no cover - setup problem, reported plainly
    sys.exit("ffht is not installed: run scripts/bench-fwht.sh (it creates scripts/.venv)")


def aligned_empty(n, dtype, offset_bytes):
    """An n-element array starting `offset_bytes` past a 64-byte boundary (as in the Rust side)."""
    size = np.dtype(dtype).itemsize
    storage = np.empty(n + 64 // size, dtype=dtype)
    skip = ((64 + offset_bytes - storage.ctypes.data % 64) % 64) // size
    return storage[skip:skip + n]


def ffht_median_s(log2, dtype, budget_s, offset_bytes):
    n = 1 << log2
    idx = np.arange(n, dtype=np.uint64)
    with np.errstate(over="ignore"):
        bits = (idx * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(11)
    a = aligned_empty(n, dtype, offset_bytes)
    a[:] = (bits.astype(np.float64) / float(1 << 53) * 2.0 - 1.0).astype(dtype)
    assert a.ctypes.data % 64 == offset_bytes
    renorm = dtype(1.0 / np.sqrt(n))
    for _ in range(5):
        ffht.fht_(a)
        a *= renorm
    times = []
    started = time.perf_counter()
    while len(times) < 7 or (time.perf_counter() - started < budget_s and len(times) < 20000):
        t0 = time.perf_counter()
        ffht.fht_(a)
        times.append(time.perf_counter() - t0)
        a *= renorm
    times.sort()
    return times[len(times) // 2]


def onepix_runs(binary, log2, precision, threads, budget_ms, offset_bytes):
    cmd = [binary, "--logs", str(log2), "--precision", precision,
           "--threads", ",".join(map(str, threads)), "--budget-ms", str(budget_ms),
           "--align-offset", str(offset_bytes)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return {r["threads"]: r["median_s"] for r in (json.loads(line) for line in out.splitlines() if line.strip())}


def fmt_s(s):
    return f"{s * 1e3:10.4f} ms" if s >= 1e-4 else f"{s * 1e6:10.2f} us"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", default="12,16,20,22", help="comma-separated log2 sizes")
    ap.add_argument("--precision", default="f32,f64", help="f32,f64")
    ap.add_argument("--budget-ms", type=int, default=400, help="time budget per measurement")
    ap.add_argument("--align-offset", type=int, default=16,
                    help="bytes past a 64-byte boundary where both libraries' data starts "
                         "(16 is what large numpy arrays and Rust Vecs usually get)")
    ap.add_argument("--onepix-bin", help="path of the fwht_timing example binary")
    ap.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    args = ap.parse_args()
    if not (0 <= args.align_offset < 64 and args.align_offset % 8 == 0):
        sys.exit(f"--align-offset {args.align_offset} out of range: allowed 0, 8, ..., 56")
    logs = [int(v) for v in args.logs.split(",")]
    dtypes = {"f32": np.float32, "f64": np.float64}
    rows = []
    for precision in args.precision.split(","):
        if precision not in dtypes:
            sys.exit(f"--precision {precision!r}: allowed f32, f64")
        for log2 in logs:
            one = (onepix_runs(args.onepix_bin, log2, precision, [1, 2], args.budget_ms, args.align_offset)
                   if args.onepix_bin else {})
            ff = ffht_median_s(log2, dtypes[precision], args.budget_ms / 1e3, args.align_offset)
            row = {"log2": log2, "precision": precision, "ffht_s": ff,
                   "onepix_1t_s": one.get(1), "onepix_2t_s": one.get(2)}
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
    if args.json:
        return
    print(f"data alignment: {args.align_offset} bytes past a 64-byte boundary; medians over repeats")
    print(f"| size | precision | onepix 1 thread | onepix 2 threads | FFHT | onepix/FFHT 1t | onepix/FFHT 2t |")
    print(f"|------|-----------|-----------------|------------------|------|----------------|----------------|")
    for r in rows:
        o1, o2, ff = r["onepix_1t_s"], r["onepix_2t_s"], r["ffht_s"]
        c1 = fmt_s(o1) if o1 else "-"
        c2 = fmt_s(o2) if o2 else "-"
        r1 = f"{o1 / ff:.2f}" if o1 else "-"
        r2 = f"{o2 / ff:.2f}" if o2 else "-"
        print(f"| 2^{r['log2']} | {r['precision']} | {c1} | {c2} | {fmt_s(ff)} | {r1} | {r2} |")


if __name__ == "__main__":
    main()
