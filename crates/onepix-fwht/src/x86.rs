//! x86_64 vector types: SSE2 (always present on x86_64) and AVX2 (runtime-detected).
//!
//! In-register stages use "permute, flip signs, add": for lanes `i` and `i ^ s`, with `p` the
//! register permuted by `s`, `v ^ sign + p` gives `v[i] + v[i^s]` in the lower lane and
//! `v[i^s] - v[i]` in the upper one. `-b + a` rounds exactly like `a - b`, so the results are
//! bit-identical to the scalar butterflies.

use crate::kernel::{self, Kernels, Vector};
use std::arch::x86_64::*;

/// Eight f32 lanes in an AVX register.
#[derive(Clone, Copy)]
pub(crate) struct Avx2F32(__m256);
/// Four f64 lanes in an AVX register.
#[derive(Clone, Copy)]
pub(crate) struct Avx2F64(__m256d);
/// Four f32 lanes in an SSE register.
#[derive(Clone, Copy)]
pub(crate) struct Sse2F32(__m128);
/// Two f64 lanes in an SSE register.
#[derive(Clone, Copy)]
pub(crate) struct Sse2F64(__m128d);

// SAFETY (all AVX impls below): `Avx2*` values are only created by `load`, which is only called
// from kernels compiled with `#[target_feature(enable = "avx2")]` and reached only after
// `is_x86_feature_detected!("avx2")`, so the AVX instructions in the safe methods always exist.
impl Vector for Avx2F32 {
    type E = f32;
    const LOG_LANES: u32 = 3;
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        Self(_mm256_loadu_ps(p))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32) {
        _mm256_storeu_ps(p, self.0)
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        // SAFETY: see the impl comment (AVX available whenever a value exists).
        unsafe { Self(_mm256_add_ps(self.0, o.0)) }
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        // SAFETY: as in `add`.
        unsafe { Self(_mm256_sub_ps(self.0, o.0)) }
    }
    #[inline(always)]
    fn intra(self) -> Self {
        // SAFETY: as in `add`.
        unsafe {
            let v = self.0;
            let p = _mm256_permute_ps(v, 0b1011_0001);
            let m = _mm256_setr_ps(0.0, -0.0, 0.0, -0.0, 0.0, -0.0, 0.0, -0.0);
            let v = _mm256_add_ps(_mm256_xor_ps(v, m), p);
            let p = _mm256_permute_ps(v, 0b0100_1110);
            let m = _mm256_setr_ps(0.0, 0.0, -0.0, -0.0, 0.0, 0.0, -0.0, -0.0);
            let v = _mm256_add_ps(_mm256_xor_ps(v, m), p);
            let p = _mm256_permute2f128_ps(v, v, 1);
            let m = _mm256_setr_ps(0.0, 0.0, 0.0, 0.0, -0.0, -0.0, -0.0, -0.0);
            Self(_mm256_add_ps(_mm256_xor_ps(v, m), p))
        }
    }
}

impl Vector for Avx2F64 {
    type E = f64;
    const LOG_LANES: u32 = 2;
    #[inline(always)]
    unsafe fn load(p: *const f64) -> Self {
        Self(_mm256_loadu_pd(p))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f64) {
        _mm256_storeu_pd(p, self.0)
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        // SAFETY: see the impl comment on `Avx2F32`.
        unsafe { Self(_mm256_add_pd(self.0, o.0)) }
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        // SAFETY: as in `add`.
        unsafe { Self(_mm256_sub_pd(self.0, o.0)) }
    }
    #[inline(always)]
    fn intra(self) -> Self {
        // SAFETY: as in `add`.
        unsafe {
            let v = self.0;
            let p = _mm256_permute_pd(v, 0b0101);
            let m = _mm256_setr_pd(0.0, -0.0, 0.0, -0.0);
            let v = _mm256_add_pd(_mm256_xor_pd(v, m), p);
            let p = _mm256_permute2f128_pd(v, v, 1);
            let m = _mm256_setr_pd(0.0, 0.0, -0.0, -0.0);
            Self(_mm256_add_pd(_mm256_xor_pd(v, m), p))
        }
    }
}

// SSE2 is part of the x86_64 baseline, so these intrinsics are always available.
impl Vector for Sse2F32 {
    type E = f32;
    const LOG_LANES: u32 = 2;
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        Self(_mm_loadu_ps(p))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32) {
        _mm_storeu_ps(p, self.0)
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        // SAFETY: SSE2 is in the x86_64 baseline (`target_feature` sse2 is always on).
        unsafe { Self(_mm_add_ps(self.0, o.0)) }
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        // SAFETY: SSE2 is in the x86_64 baseline (`target_feature` sse2 is always on).
        unsafe { Self(_mm_sub_ps(self.0, o.0)) }
    }
    #[inline(always)]
    fn intra(self) -> Self {
        // SAFETY: SSE2 is in the x86_64 baseline (`target_feature` sse2 is always on).
        unsafe {
            let v = self.0;
            let p = _mm_shuffle_ps(v, v, 0b1011_0001);
            let v = _mm_add_ps(_mm_xor_ps(v, _mm_setr_ps(0.0, -0.0, 0.0, -0.0)), p);
            let p = _mm_shuffle_ps(v, v, 0b0100_1110);
            Self(_mm_add_ps(
                _mm_xor_ps(v, _mm_setr_ps(0.0, 0.0, -0.0, -0.0)),
                p,
            ))
        }
    }
}

impl Vector for Sse2F64 {
    type E = f64;
    const LOG_LANES: u32 = 1;
    #[inline(always)]
    unsafe fn load(p: *const f64) -> Self {
        Self(_mm_loadu_pd(p))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f64) {
        _mm_storeu_pd(p, self.0)
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        // SAFETY: SSE2 is in the x86_64 baseline (`target_feature` sse2 is always on).
        unsafe { Self(_mm_add_pd(self.0, o.0)) }
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        // SAFETY: SSE2 is in the x86_64 baseline (`target_feature` sse2 is always on).
        unsafe { Self(_mm_sub_pd(self.0, o.0)) }
    }
    #[inline(always)]
    fn intra(self) -> Self {
        // SAFETY: SSE2 is in the x86_64 baseline (`target_feature` sse2 is always on).
        unsafe {
            let v = self.0;
            let p = _mm_shuffle_pd(v, v, 0b01);
            Self(_mm_add_pd(_mm_xor_pd(v, _mm_setr_pd(0.0, -0.0)), p))
        }
    }
}

/// Entry points: one `#[target_feature]` function per (ISA, type, leaf) so the generic kernel is
/// compiled with that ISA enabled.
macro_rules! entry_points {
    ($block:ident, $rows:ident, $v:ty, $e:ty $(, $feat:literal)?) => {
        /// # Safety
        /// See `kernel::block`; the ISA must be available.
        $(#[target_feature(enable = $feat)])?
        unsafe fn $block(p: *mut $e, log_n: u32) {
            kernel::block::<$v>(p, log_n)
        }
        /// # Safety
        /// See `kernel::rows`; the ISA must be available.
        $(#[target_feature(enable = $feat)])?
        unsafe fn $rows(p: *mut $e, k: u32, stride: usize, ncols: usize, chunk: usize) {
            kernel::rows::<$v>(p, k, stride, ncols, chunk)
        }
    };
}

entry_points!(block_avx2_f32, rows_avx2_f32, Avx2F32, f32, "avx2");
entry_points!(block_avx2_f64, rows_avx2_f64, Avx2F64, f64, "avx2");
entry_points!(block_sse2_f32, rows_sse2_f32, Sse2F32, f32);
entry_points!(block_sse2_f64, rows_sse2_f64, Sse2F64, f64);

/// AVX2 kernels for f32, if this CPU has AVX2.
pub(crate) fn avx2_f32() -> Option<Kernels<f32>> {
    is_x86_feature_detected!("avx2").then_some(Kernels {
        name: "avx2",
        lanes: Avx2F32::LANES,
        block: block_avx2_f32,
        rows: rows_avx2_f32,
    })
}

/// AVX2 kernels for f64, if this CPU has AVX2.
pub(crate) fn avx2_f64() -> Option<Kernels<f64>> {
    is_x86_feature_detected!("avx2").then_some(Kernels {
        name: "avx2",
        lanes: Avx2F64::LANES,
        block: block_avx2_f64,
        rows: rows_avx2_f64,
    })
}

/// SSE2 kernels for f32 (always available on x86_64).
pub(crate) fn sse2_f32() -> Kernels<f32> {
    Kernels {
        name: "sse2",
        lanes: Sse2F32::LANES,
        block: block_sse2_f32,
        rows: rows_sse2_f32,
    }
}

/// SSE2 kernels for f64 (always available on x86_64).
pub(crate) fn sse2_f64() -> Kernels<f64> {
    Kernels {
        name: "sse2",
        lanes: Sse2F64::LANES,
        block: block_sse2_f64,
        rows: rows_sse2_f64,
    }
}
