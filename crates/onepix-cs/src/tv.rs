//! Total-variation regularised least squares by monotone FISTA with adaptive restart.
//!
//! Problem (internal units, see [`crate::operator`]):
//!
//! `min_u F(u) = ½ Σ_k w_k ((Q·u)_k − b_k)² + λ·TV(u)`
//!
//! with `w_k ∈ [0, 1]` the relative inverse noise variance of coefficient `k` (0 for unmeasured
//! patterns, 1 for the best measured one) and TV isotropic. The data term's gradient
//! `Q·(w ⊙ (Q·u − b))` has Lipschitz constant `max w = 1`, so the step is 1.
//!
//! Each iteration: one FWHT for the gradient at the momentum point `v` (its transform `Q·v` is a
//! linear combination of transforms already known), the TV prox by a few warm-started iterations
//! of Beck–Teboulle's fast gradient projection on the dual, one FWHT of the candidate `z` (for
//! `F(z)` and the next combination). So the operator costs exactly two transforms per iteration.
//!
//! Monotone (MFISTA-style) with function-value restart (O'Donoghue–Candès): a candidate that
//! does not lower `F` is rejected, the momentum is reset and the next step is a plain proximal
//! gradient step from the current iterate; its prox gets more dual iterations. The objective
//! history is therefore non-increasing by construction.
//!
//! Stopping: the relative change `‖z − u‖/‖u‖` of an accepted step below `tolerance`
//! (converged), three plain steps in a row that do not lower `F` (converged: `u` is a fixed point of
//! the prox-gradient map to the prox's accuracy), the iteration cap or the time budget.

use std::time::Instant;

use crate::operator::{divergence, orthonormal_fwht, total_variation};
use crate::CsError;

/// Dual iterations of the TV prox per outer iteration (warm-started, so a few suffice).
pub const PROX_ITERATIONS: usize = 10;

/// What the TV solver returns.
#[derive(Debug, Clone, PartialEq)]
pub struct TvSolution {
    /// The image, internal units, n² row-major.
    pub image: Vec<f64>,
    /// Outer iterations run.
    pub iterations: usize,
    /// `F` of the initial image then of the iterate after each outer iteration (non-increasing).
    pub objective: Vec<f64>,
    /// Relative weighted data residual `‖√w ⊙ (Q·u − b)‖ / ‖√w ⊙ b‖`.
    pub residual: f64,
    /// Whether a tolerance test stopped the solver (not the cap or the budget).
    pub converged: bool,
}

/// Stopping rules of the iterative solvers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stopping {
    /// Iteration cap.
    pub max_iterations: usize,
    /// Relative-change tolerance.
    pub tolerance: f64,
    /// Wall-clock budget, in seconds (`None`: no limit).
    pub time_s: Option<f64>,
    /// Threads for the transforms.
    pub threads: usize,
}

/// TV prox `argmin_v ½‖v − z‖² + μ·TV(v)` by fast gradient projection on the dual, warm-started
/// from `(px, py)` which it updates. `v` receives the result.
///
/// Each dual iteration is two fused passes over the image: `v = z + μ·div r`, then per pixel the
/// gradient of `v`, the projected step and the momentum update (no temporaries).
#[allow(clippy::too_many_arguments)]
fn tv_prox(
    n: usize,
    z: &[f64],
    mu: f64,
    iterations: usize,
    px: &mut [f64],
    py: &mut [f64],
    work: &mut ProxWork,
    v: &mut [f64],
) {
    if mu <= 0.0 {
        v.copy_from_slice(z);
        return;
    }
    // Dual: min_{|p|≤1} ½‖z + μ·div p‖²; gradient −μ∇v, Lipschitz 8μ², step 1/(8μ²).
    let step = 1.0 / (8.0 * mu);
    let ProxWork { rx, ry } = work;
    rx.copy_from_slice(px);
    ry.copy_from_slice(py);
    let mut t = 1.0f64;
    for _ in 0..iterations {
        primal(n, z, mu, rx, ry, v);
        let t_next = (1.0 + (1.0 + 4.0 * t * t).sqrt()) / 2.0;
        let beta = (t - 1.0) / t_next;
        for i in 0..n {
            let row = i * n..(i + 1) * n;
            let vr = &v[row.clone()];
            // The last row has no y difference (Neumann): difference against itself.
            let vn = if i + 1 < n {
                &v[(i + 1) * n..(i + 2) * n]
            } else {
                vr
            };
            dual_row(
                vr,
                vn,
                step,
                beta,
                &mut rx[row.clone()],
                &mut ry[row.clone()],
                &mut px[row.clone()],
                &mut py[row],
            );
        }
        t = t_next;
    }
    primal(n, z, mu, px, py, v);
}

/// One row of the dual step: gradient of `v` (this row `vr`, next row `vn`), projected step from
/// `r`, then `r ← q + β(q − p)`, `p ← q`. Written over equal-length slices so it vectorises.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn dual_row(
    vr: &[f64],
    vn: &[f64],
    step: f64,
    beta: f64,
    rx: &mut [f64],
    ry: &mut [f64],
    px: &mut [f64],
    py: &mut [f64],
) {
    let n = vr.len();
    let update = |gx: f64, gy: f64, rx: &mut f64, ry: &mut f64, px: &mut f64, py: &mut f64| {
        let a = *rx + step * gx;
        let b = *ry + step * gy;
        let scale = 1.0 / (a * a + b * b).sqrt().max(1.0);
        let (qx, qy) = (a * scale, b * scale);
        *rx = qx + beta * (qx - *px);
        *ry = qy + beta * (qy - *py);
        *px = qx;
        *py = qy;
    };
    let (rx_head, rx_last) = rx.split_at_mut(n - 1);
    let (ry_head, ry_last) = ry.split_at_mut(n - 1);
    let (px_head, px_last) = px.split_at_mut(n - 1);
    let (py_head, py_last) = py.split_at_mut(n - 1);
    for ((((((v0, v1), vd), rx), ry), px), py) in vr[..n - 1]
        .iter()
        .zip(&vr[1..])
        .zip(&vn[..n - 1])
        .zip(rx_head.iter_mut())
        .zip(ry_head.iter_mut())
        .zip(px_head.iter_mut())
        .zip(py_head.iter_mut())
    {
        update(v1 - v0, vd - v0, rx, ry, px, py);
    }
    update(
        0.0,
        vn[n - 1] - vr[n - 1],
        &mut rx_last[0],
        &mut ry_last[0],
        &mut px_last[0],
        &mut py_last[0],
    );
}

/// `v = z + μ·div p`, one pass.
fn primal(n: usize, z: &[f64], mu: f64, px: &[f64], py: &[f64], v: &mut [f64]) {
    divergence(n, px, py, v);
    for (vi, &zi) in v.iter_mut().zip(z) {
        *vi = zi + mu * *vi;
    }
}

/// Scratch of [`tv_prox`]: the extrapolated dual point.
struct ProxWork {
    rx: Vec<f64>,
    ry: Vec<f64>,
}

/// `½ Σ w (qu − b)²`.
fn data_term(weights: &[f64], b: &[f64], qu: &[f64]) -> f64 {
    0.5 * weights
        .iter()
        .zip(b)
        .zip(qu)
        .map(|((w, b), q)| w * (q - b) * (q - b))
        .sum::<f64>()
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Solve the TV problem from `start` (internal units). `weights` and `b` are full-length natural
/// order (unmeasured: weight 0), `max weights` must be ≤ 1.
pub(crate) fn solve(
    n: usize,
    weights: &[f64],
    b: &[f64],
    lambda: f64,
    start: &[f64],
    stopping: &Stopping,
) -> Result<TvSolution, CsError> {
    let started = Instant::now();
    let count = n * n;
    let threads = stopping.threads;
    let objective_of =
        |qu: &[f64], u: &[f64]| data_term(weights, b, qu) + lambda * total_variation(n, u);

    let mut u = start.to_vec();
    let mut qu = u.clone();
    orthonormal_fwht(&mut qu, threads)?;
    let mut fu = objective_of(&qu, &u);
    let mut v = u.clone();
    let mut qv = qu.clone();
    let mut z = vec![0.0; count];
    let mut qz = vec![0.0; count];
    let mut grad = vec![0.0; count];
    let (mut px, mut py) = (vec![0.0; count], vec![0.0; count]);
    let mut work = ProxWork {
        rx: vec![0.0; count],
        ry: vec![0.0; count],
    };
    let mut objective = vec![fu];
    let mut t = 1.0f64;
    let mut plain_failures = 0usize;
    let mut prox_iterations = PROX_ITERATIONS;
    let mut converged = false;
    let mut iterations = 0;
    let step = 1.0;

    while iterations < stopping.max_iterations {
        if let Some(limit) = stopping.time_s {
            if started.elapsed().as_secs_f64() >= limit {
                break;
            }
        }
        iterations += 1;
        // Gradient step from v: z⁰ = v − Q(w ⊙ (Qv − b)).
        for i in 0..count {
            grad[i] = weights[i] * (qv[i] - b[i]);
        }
        orthonormal_fwht(&mut grad, threads)?;
        for i in 0..count {
            grad[i] = v[i] - step * grad[i];
        }
        tv_prox(
            n,
            &grad,
            step * lambda,
            prox_iterations,
            &mut px,
            &mut py,
            &mut work,
            &mut z,
        );
        qz.copy_from_slice(&z);
        orthonormal_fwht(&mut qz, threads)?;
        let fz = objective_of(&qz, &z);
        if fz <= fu {
            plain_failures = 0;
            prox_iterations = PROX_ITERATIONS;
            let t_next = (1.0 + (1.0 + 4.0 * t * t).sqrt()) / 2.0;
            let beta = (t - 1.0) / t_next;
            let mut change = 0.0;
            for i in 0..count {
                let d = z[i] - u[i];
                change += d * d;
                v[i] = z[i] + beta * d;
                qv[i] = qz[i] + beta * (qz[i] - qu[i]);
            }
            std::mem::swap(&mut u, &mut z);
            std::mem::swap(&mut qu, &mut qz);
            fu = fz;
            t = t_next;
            objective.push(fu);
            if change.sqrt() <= stopping.tolerance * norm(&u).max(f64::MIN_POSITIVE) {
                converged = true;
                break;
            }
        } else {
            objective.push(fu);
            // Momentum went uphill: restart from u. A plain step that still fails means u is
            // stationary to the prox's accuracy; give the prox 4× the iterations, twice, before stopping.
            if t == 1.0 {
                plain_failures += 1;
                if plain_failures >= 3 {
                    converged = true;
                    break;
                }
                prox_iterations *= 4;
            }
            t = 1.0;
            v.copy_from_slice(&u);
            qv.copy_from_slice(&qu);
        }
    }
    let (mut num, mut den) = (0.0, 0.0);
    for i in 0..count {
        num += weights[i] * (qu[i] - b[i]) * (qu[i] - b[i]);
        den += weights[i] * b[i] * b[i];
    }
    let residual = if den > 0.0 { (num / den).sqrt() } else { 0.0 };
    Ok(TvSolution {
        image: u,
        iterations,
        objective,
        residual,
        converged,
    })
}

/// Dual/primal step balance ρ of the Chambolle–Pock solver (best of 0.3, 1, 3 on the test scenes).
pub const PRIMAL_DUAL_RHO: f64 = 0.3;

/// The same problem by Chambolle–Pock's primal–dual algorithm (no inner loop).
///
/// `K = (Q, ∇)`, `‖K‖² ≤ 9`; steps `τ = 1/(3ρ)`, `σ = ρ/3` (`τσ‖K‖² ≤ 1`). Per iteration: `Q·ū`
/// and `Q·q` (two FWHTs), one gradient and one divergence pass. The objective is not monotone;
/// it stops on the relative change of `u`, the cap or the budget, and `objective` holds `F` of
/// the start and of the result only.
pub(crate) fn solve_primal_dual(
    n: usize,
    weights: &[f64],
    b: &[f64],
    lambda: f64,
    start: &[f64],
    stopping: &Stopping,
    rho: f64,
) -> Result<TvSolution, CsError> {
    let started = Instant::now();
    let count = n * n;
    let threads = stopping.threads;
    let (tau, sigma) = (1.0 / (3.0 * rho), rho / 3.0);
    let objective_of = |u: &[f64]| -> Result<f64, CsError> {
        let mut qu = u.to_vec();
        orthonormal_fwht(&mut qu, threads)?;
        Ok(data_term(weights, b, &qu) + lambda * total_variation(n, u))
    };
    let first = objective_of(start)?;
    let mut u = start.to_vec();
    let mut bar = start.to_vec();
    let mut q = vec![0.0; count];
    let mut work = vec![0.0; count];
    let (mut px, mut py) = (vec![0.0; count], vec![0.0; count]);
    let (mut gx, mut gy) = (vec![0.0; count], vec![0.0; count]);
    let mut converged = false;
    let mut iterations = 0;
    while iterations < stopping.max_iterations {
        if let Some(limit) = stopping.time_s {
            if started.elapsed().as_secs_f64() >= limit {
                break;
            }
        }
        iterations += 1;
        // Dual ascent on the data term: prox of σ f*, f = ½Σ w (s − b)².
        work.copy_from_slice(&bar);
        orthonormal_fwht(&mut work, threads)?;
        for i in 0..count {
            let s = q[i] + sigma * work[i];
            q[i] = (s - sigma * b[i]) * weights[i] / (weights[i] + sigma);
        }
        // Dual ascent on the TV term: projection onto |p| ≤ λ.
        crate::operator::gradient(n, &bar, &mut gx, &mut gy);
        for i in 0..count {
            let a = px[i] + sigma * gx[i];
            let c = py[i] + sigma * gy[i];
            let scale = lambda / (a * a + c * c).sqrt().max(lambda);
            px[i] = if lambda > 0.0 { a * scale } else { 0.0 };
            py[i] = if lambda > 0.0 { c * scale } else { 0.0 };
        }
        // Primal descent: u ← u − τ(Qᵀq − div p), then ū = 2u_new − u.
        work.copy_from_slice(&q);
        orthonormal_fwht(&mut work, threads)?;
        divergence(n, &px, &py, &mut gx);
        let (mut change, mut size) = (0.0, 0.0);
        for i in 0..count {
            let next = u[i] - tau * (work[i] - gx[i]);
            let d = next - u[i];
            change += d * d;
            size += next * next;
            bar[i] = next + d;
            u[i] = next;
        }
        if change.sqrt() <= stopping.tolerance * size.sqrt().max(f64::MIN_POSITIVE) {
            converged = true;
            break;
        }
    }
    let mut qu = u.clone();
    orthonormal_fwht(&mut qu, threads)?;
    let last = data_term(weights, b, &qu) + lambda * total_variation(n, &u);
    let (mut num, mut den) = (0.0, 0.0);
    for i in 0..count {
        num += weights[i] * (qu[i] - b[i]) * (qu[i] - b[i]);
        den += weights[i] * b[i] * b[i];
    }
    Ok(TvSolution {
        image: u,
        iterations,
        objective: vec![first, last],
        residual: if den > 0.0 { (num / den).sqrt() } else { 0.0 },
        converged,
    })
}
