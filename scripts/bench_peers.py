#!/usr/bin/env python3
"""Peer-tool benchmark (SPyRiT 3.x, DeepInverse) for the onepix record.

CPU only, torch.set_num_threads(2). Scene: /tmp/peer_scene_N.npy if present,
else a synthetic binary piecewise-constant scene (rectangles + disc, 0/1).
PSNR uses data range 1 against the scene. Times are medians after warm-up.
"""
import math
import os
import statistics
import time

import numpy as np
import torch

torch.set_num_threads(2)
torch.manual_seed(0)

import spyrit  # noqa: E402
import spyrit.core.meas as smeas  # noqa: E402
import spyrit.core.prep as sprep  # noqa: E402
import spyrit.core.recon as srecon  # noqa: E402
import deepinv  # noqa: E402
from deepinv.physics import SinglePixelCamera  # noqa: E402

try:
    from importlib.metadata import version as _v
except ImportError:  # pragma: no cover
    _v = None


def pkg_version(name, mod):
    try:
        return _v(name)
    except Exception:
        return getattr(mod, "__version__", "?")


def scene(n):
    p = f"/tmp/peer_scene_{n}.npy"
    if os.path.exists(p):
        a = np.load(p).astype(np.float32)
        assert a.shape == (n, n), (p, a.shape)
        return a, p
    a = np.zeros((n, n), np.float32)
    f = n / 64.0
    def rect(r0, r1, c0, c1):
        a[int(r0 * f):int(r1 * f), int(c0 * f):int(c1 * f)] = 1.0
    rect(6, 20, 6, 40)     # bar
    rect(24, 58, 8, 18)    # vertical bar
    rect(40, 52, 26, 58)   # lower block
    yy, xx = np.mgrid[0:n, 0:n]
    cy, cx, r = 20 * f, 46 * f, 10 * f
    a[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = 1.0
    return a, "synthetic"


def psnr(x, ref):
    mse = float(np.mean((np.asarray(x, np.float64) - ref) ** 2))
    return float("inf") if mse == 0 else 10 * math.log10(1.0 / mse)


def median_time(fn, warm=3, reps=15):
    for _ in range(warm):
        fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def ms(t):
    return f"{t * 1e3:.3f}"


RATIOS = (0.1, 0.25)
NOISE_SIGMA = 1.0  # Gaussian noise, absolute std per split measurement
# (units: a fully-on pixel contributes 1 per pattern), i.e. same count noise at every N


# ------------------------------------------------------------------ SPyRiT
def spyrit_rows(n, img):
    rows = []
    x = torch.from_numpy(img)[None, None]  # (1,1,n,n)
    i, j = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    orders = {
        # SPyRiT default (order=None): row-major over the sequency-ordered
        # 2D Walsh coefficients, i.e. keeps whole low-sequency rows.
        "default (order=None)": None,
        # Low-sequency-first (anti-diagonal) order passed as SPyRiT's `order`
        # matrix (highest value kept first); stand-in for a variance map,
        # which SPyRiT normally gets from a trained covariance (not shipped).
        "low-seq i+j": -(i + j).float() - 1e-3 * i.float(),
    }
    for ratio in RATIOS:
        M = int(round(ratio * n * n))
        for oname, order in orders.items():
            for noisy in (False, True):
                acqu = smeas.HadamSplit2d(n, M, order=order)
                net = srecon.PinvNet(acqu, sprep.Unsplit(), use_fast_pinv=True)
                with torch.no_grad():
                    y = net.acquire(x)  # (1,1,2M) split measurements
                    if noisy:
                        g = torch.Generator().manual_seed(1)
                        y = y + NOISE_SIGMA * torch.randn(
                            y.shape, generator=g)
                    rec = net.reconstruct(y)
                    assert rec.shape[-2:] == (n, n), rec.shape
                    t = median_time(lambda: net.reconstruct(y))
                    tm = median_time(lambda: net.acquire(x))
                rows.append((
                    "SPyRiT HadamSplit2d+Unsplit+PinvNet (fast_pinv)",
                    f"{n}x{n}", f"{ratio}", oname,
                    f"gauss sigma={NOISE_SIGMA:g}" if noisy else "none",
                    f"{psnr(rec[0, 0].numpy(), img):.2f}", ms(t), ms(tm),
                ))
    return rows


# ------------------------------------------------------------ DeepInverse
def deepinv_quality_rows(n, img):
    rows = []
    x = torch.from_numpy(img)[None, None]
    for ratio in RATIOS:
        m = int(round(ratio * n * n))
        phys = SinglePixelCamera(m=m, img_size=(1, n, n), fast=True)
        assert int(phys.mask.sum().item()) == m
        with torch.no_grad():
            y = phys.A(x)
            xd = phys.A_dagger(y)
            xa = phys.A_adjoint(y)
            t = median_time(lambda: phys.A_dagger(y))
            tf = median_time(lambda: phys.A(x))
        rows.append((
            "DeepInverse SinglePixelCamera(fast) A_dagger", f"{n}x{n}",
            f"{ratio}", "sequency (default)", "none",
            f"{psnr(xd[0, 0].numpy(), img):.2f}", ms(t), ms(tf),
        ))
        rows.append((
            "DeepInverse SinglePixelCamera(fast) A_adjoint", f"{n}x{n}",
            f"{ratio}", "sequency (default)", "none",
            f"{psnr(xa[0, 0].numpy(), img):.2f}", "", "",
        ))
    return rows


def deepinv_speed_rows():
    rows = []
    for n in (64, 256, 1024):
        m = int(round(0.25 * n * n))
        phys = SinglePixelCamera(m=m, img_size=(1, n, n), fast=True)
        x = torch.rand(1, 1, n, n)
        reps = 15 if n <= 256 else 7
        with torch.no_grad():
            y = phys.A(x)
            tf = median_time(lambda: phys.A(x), reps=reps)
            ta = median_time(lambda: phys.A_adjoint(y), reps=reps)
        rows.append((f"{n}x{n}", str(m), ms(tf), ms(ta)))
    return rows


def spyrit_speed_rows():
    rows = []
    for n in (64, 256, 1024):
        m = int(round(0.25 * n * n))
        try:
            acqu = smeas.HadamSplit2d(n, m)
            x = torch.rand(1, 1, n, n)
            reps = 15 if n <= 256 else 7
            with torch.no_grad():
                y = acqu(x)
                mm = sprep.Unsplit()(y)
                tf = median_time(lambda: acqu(x), reps=reps)
                ta = median_time(lambda: acqu.fast_pinv(mm), reps=reps)
            rows.append((f"{n}x{n}", str(m), ms(tf), ms(ta)))
        except Exception as e:  # report, don't die
            rows.append((f"{n}x{n}", str(m), f"failed: {type(e).__name__}: {e}"[:80], ""))
    return rows


def table(header, rows):
    out = ["| " + " | ".join(header) + " |",
           "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def main():
    print(f"torch {torch.__version__}, spyrit {pkg_version('spyrit', spyrit)}, "
          f"deepinv {pkg_version('deepinv', deepinv)}, numpy {np.__version__}; "
          f"threads={torch.get_num_threads()}, cpu_count={os.cpu_count()}\n")
    qrows = []
    for n in (64, 128, 256):
        img, src = scene(n)
        print(f"scene {n}x{n}: {src}, mean={img.mean():.3f}")
        qrows += spyrit_rows(n, img)
        if n in (64, 128):
            qrows += deepinv_quality_rows(n, img)
    print()
    print("### Reconstruction quality and time (PSNR vs scene, data range 1)\n")
    print(table(["method", "N", "ratio", "order", "noise", "PSNR dB",
                 "recon ms (median)", "forward ms (median)"], qrows))
    print("\n### DeepInverse SinglePixelCamera(fast=True) operator time, m=0.25*N^2\n")
    print(table(["N", "m", "A (forward) ms", "A_adjoint ms"], deepinv_speed_rows()))
    print("\n### SPyRiT HadamSplit2d operator time, M=0.25*N^2 (forward = split "
          "2M meas; inverse = fast_pinv of M unsplit meas)\n")
    print(table(["N", "M", "forward ms", "fast_pinv ms"], spyrit_speed_rows()))


if __name__ == "__main__":
    main()
