//! ISA-generic transform kernels.
//!
//! The kernels are written once against [`Vector`] (one SIMD register of elements) and
//! monomorphised per instruction set; every helper is `#[inline(always)]` so that the whole
//! kernel is compiled inside the `#[target_feature]` entry point of its ISA (see `x86.rs`).
//!
//! Work is split into two leaf operations that the driver in `lib.rs` composes:
//! * [`block`]: the complete transform of an L1-resident block (first pass does the in-register
//!   stages plus three across-register stages, then radix-8 passes).
//! * [`rows`]: `k` large-stride stages across `2^k` rows of a column range, walked in
//!   column chunks small enough that all `k` stages run while the chunk is in L1, so memory is
//!   streamed once per `k` stages instead of once per stage.

use crate::Float;

/// One SIMD register's worth of transform elements with its butterflies.
///
/// Implementations exist only for instruction sets the running CPU supports, and values are
/// created only by [`Vector::load`] inside kernels compiled for that ISA, which is why the
/// arithmetic methods can be safe.
pub(crate) trait Vector: Copy {
    /// Scalar element type.
    type E: Float;
    /// log2 of the lane count.
    const LOG_LANES: u32;
    /// Lane count.
    const LANES: usize = 1 << Self::LOG_LANES;
    /// Unaligned load of `LANES` elements.
    ///
    /// # Safety
    /// `p` must be valid for reading `LANES` elements and the ISA must be available.
    unsafe fn load(p: *const Self::E) -> Self;
    /// Unaligned store of `LANES` elements.
    ///
    /// # Safety
    /// `p` must be valid for writing `LANES` elements.
    unsafe fn store(self, p: *mut Self::E);
    /// Lane-wise sum.
    fn add(self, o: Self) -> Self;
    /// Lane-wise difference.
    fn sub(self, o: Self) -> Self;
    /// All `LOG_LANES` butterfly stages between lanes of this register (natural order).
    fn intra(self) -> Self;
}

/// Scalar "vector" of one lane: the portable fallback (contiguous column loops still
/// autovectorise where the compiler can prove it safe).
#[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
#[derive(Clone, Copy)]
pub(crate) struct Scalar<E>(E);

impl<E: Float> Vector for Scalar<E> {
    type E = E;
    const LOG_LANES: u32 = 0;
    #[inline(always)]
    unsafe fn load(p: *const E) -> Self {
        Self(p.read())
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut E) {
        p.write(self.0)
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        Self(self.0 + o.0)
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        Self(self.0 - o.0)
    }
    #[inline(always)]
    fn intra(self) -> Self {
        self
    }
}

#[inline(always)]
fn bf<V: Vector>(a: V, b: V) -> (V, V) {
    (a.add(b), a.sub(b))
}

/// Three butterfly stages across eight registers (row bits 0, 1, 2).
#[inline(always)]
fn radix8<V: Vector>(x: [V; 8]) -> [V; 8] {
    let [x0, x1, x2, x3, x4, x5, x6, x7] = x;
    let (x0, x1) = bf(x0, x1);
    let (x2, x3) = bf(x2, x3);
    let (x4, x5) = bf(x4, x5);
    let (x6, x7) = bf(x6, x7);
    let (x0, x2) = bf(x0, x2);
    let (x1, x3) = bf(x1, x3);
    let (x4, x6) = bf(x4, x6);
    let (x5, x7) = bf(x5, x7);
    let (x0, x4) = bf(x0, x4);
    let (x1, x5) = bf(x1, x5);
    let (x2, x6) = bf(x2, x6);
    let (x3, x7) = bf(x3, x7);
    [x0, x1, x2, x3, x4, x5, x6, x7]
}

/// Radix-8 over rows `p + j*stride` (j < 8), columns `0..ncols` (a multiple of `LANES`).
#[inline(always)]
unsafe fn radix8_rows<V: Vector>(p: *mut V::E, stride: usize, ncols: usize) {
    let mut c = 0;
    while c < ncols {
        let q = p.add(c);
        let x = radix8([
            V::load(q),
            V::load(q.add(stride)),
            V::load(q.add(2 * stride)),
            V::load(q.add(3 * stride)),
            V::load(q.add(4 * stride)),
            V::load(q.add(5 * stride)),
            V::load(q.add(6 * stride)),
            V::load(q.add(7 * stride)),
        ]);
        for (j, v) in x.into_iter().enumerate() {
            v.store(q.add(j * stride));
        }
        c += V::LANES;
    }
}

/// Radix-4 over rows `p + j*stride` (j < 4), columns `0..ncols`.
#[inline(always)]
unsafe fn radix4_rows<V: Vector>(p: *mut V::E, stride: usize, ncols: usize) {
    let mut c = 0;
    while c < ncols {
        let q = p.add(c);
        let (x0, x1) = bf(V::load(q), V::load(q.add(stride)));
        let (x2, x3) = bf(V::load(q.add(2 * stride)), V::load(q.add(3 * stride)));
        let (x0, x2) = bf(x0, x2);
        let (x1, x3) = bf(x1, x3);
        x0.store(q);
        x1.store(q.add(stride));
        x2.store(q.add(2 * stride));
        x3.store(q.add(3 * stride));
        c += V::LANES;
    }
}

/// Radix-2 over rows `p` and `p + stride`, columns `0..ncols`.
#[inline(always)]
unsafe fn radix2_rows<V: Vector>(p: *mut V::E, stride: usize, ncols: usize) {
    let mut c = 0;
    while c < ncols {
        let q = p.add(c);
        let (x0, x1) = bf(V::load(q), V::load(q.add(stride)));
        x0.store(q);
        x1.store(q.add(stride));
        c += V::LANES;
    }
}

/// Radix-2^g (g in 1..=3) over rows `p + j*stride`, columns `0..ncols`.
///
/// Callers' buffers are often only 16-byte aligned (large `Vec`s from the system allocator),
/// which makes every other 32-byte access split a cache line. Long column runs are therefore
/// peeled: a few scalar columns up to the next vector boundary, aligned vectors, a scalar tail.
/// Rows stay aligned with row 0 because the stride is a multiple of the lane count, and scalar
/// butterflies round exactly like vector ones.
#[inline(always)]
unsafe fn radix_rows<V: Vector>(g: u32, p: *mut V::E, stride: usize, ncols: usize) {
    let size = std::mem::size_of::<V::E>();
    let misalign = (p as usize) % (V::LANES * size);
    if V::LANES == 1 || misalign == 0 || ncols < PEEL_MIN_VECTORS * V::LANES {
        radix_rows_unpeeled::<V>(g, p, stride, ncols);
        return;
    }
    let head = V::LANES - misalign / size;
    let tail = V::LANES - head;
    radix_rows_unpeeled::<Scalar<V::E>>(g, p, stride, head);
    radix_rows_unpeeled::<V>(g, p.add(head), stride, ncols - V::LANES);
    radix_rows_unpeeled::<Scalar<V::E>>(g, p.add(ncols - tail), stride, tail);
}

/// Column runs shorter than this many vectors are not worth peeling for alignment.
const PEEL_MIN_VECTORS: usize = 32;

/// [`radix_rows`] without the alignment peeling.
#[inline(always)]
unsafe fn radix_rows_unpeeled<V: Vector>(g: u32, p: *mut V::E, stride: usize, ncols: usize) {
    match g {
        3 => radix8_rows::<V>(p, stride, ncols),
        2 => radix4_rows::<V>(p, stride, ncols),
        _ => radix2_rows::<V>(p, stride, ncols),
    }
}

/// Plain radix-2 transform for blocks too small for the vector kernel.
///
/// # Safety
/// `p` must be valid for reads and writes of `n` elements.
#[inline(always)]
unsafe fn tiny<E: Float>(p: *mut E, n: usize) {
    let mut h = 1;
    while h < n {
        let mut base = 0;
        while base < n {
            for i in base..base + h {
                let (u, v) = (p.add(i).read(), p.add(i + h).read());
                p.add(i).write(u + v);
                p.add(i + h).write(u - v);
            }
            base += 2 * h;
        }
        h *= 2;
    }
}

/// Complete in-place transform of `2^log_n` contiguous elements (meant to be L1-resident).
///
/// # Safety
/// `p` must be valid for reads and writes of `2^log_n` elements and the ISA of `V` available.
#[inline(always)]
pub(crate) unsafe fn block<V: Vector>(p: *mut V::E, log_n: u32) {
    let n = 1usize << log_n;
    let first = V::LOG_LANES + 3;
    if log_n < first {
        tiny(p, n);
        return;
    }
    // In-register stages plus three across-register stages in one pass.
    let group = 8 * V::LANES;
    let mut g = 0;
    while g < n {
        let q = p.add(g);
        let x = radix8([
            V::load(q).intra(),
            V::load(q.add(V::LANES)).intra(),
            V::load(q.add(2 * V::LANES)).intra(),
            V::load(q.add(3 * V::LANES)).intra(),
            V::load(q.add(4 * V::LANES)).intra(),
            V::load(q.add(5 * V::LANES)).intra(),
            V::load(q.add(6 * V::LANES)).intra(),
            V::load(q.add(7 * V::LANES)).intra(),
        ]);
        for (j, v) in x.into_iter().enumerate() {
            v.store(q.add(j * V::LANES));
        }
        g += group;
    }
    let mut s = first;
    while s < log_n {
        let k = (log_n - s).min(3);
        let h = 1usize << s;
        let span = h << k;
        let mut base = 0;
        while base < n {
            radix_rows::<V>(k, p.add(base), h, h);
            base += span;
        }
        s += k;
    }
}

/// `k` stages across the `2^k` rows `p + r*stride`, for columns `0..ncols`.
///
/// Columns are walked in chunks of `chunk` so that all `k` stages of one chunk run while it is
/// in L1; stages are grouped three at a time (radix-8), the remainder radix-4/radix-2.
///
/// # Safety
/// Every row must be valid for reads and writes of `ncols` elements; `ncols` and `chunk` must
/// be multiples of `LANES`, and the ISA of `V` available.
#[inline(always)]
pub(crate) unsafe fn rows<V: Vector>(
    p: *mut V::E,
    k: u32,
    stride: usize,
    ncols: usize,
    chunk: usize,
) {
    let mut c = 0;
    while c < ncols {
        let w = chunk.min(ncols - c);
        let q = p.add(c);
        let mut j = 0;
        while j < k {
            let g = (k - j).min(3);
            let row_stride = stride << j;
            for hi in 0..1usize << (k - j - g) {
                for lo in 0..1usize << j {
                    let r = (hi << (j + g)) | lo;
                    radix_rows::<V>(g, q.add(r * stride), row_stride, w);
                }
            }
            j += g;
        }
        c += w;
    }
}

/// The two leaf operations of one ISA for element type `E`, plus its name for reports.
#[derive(Clone, Copy)]
pub struct Kernels<E> {
    /// Instruction set name ("avx2", "sse2", "scalar").
    pub name: &'static str,
    /// Lane count of the vector kernels (column ranges are split in multiples of this).
    pub lanes: usize,
    /// See [`block`].
    pub block: unsafe fn(*mut E, u32),
    /// See [`rows`].
    pub rows: unsafe fn(*mut E, u32, usize, usize, usize),
}

/// # Safety
/// See [`block`].
#[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
unsafe fn block_scalar<E: Float>(p: *mut E, log_n: u32) {
    block::<Scalar<E>>(p, log_n)
}

/// # Safety
/// See [`rows`].
#[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
unsafe fn rows_scalar<E: Float>(p: *mut E, k: u32, stride: usize, ncols: usize, chunk: usize) {
    rows::<Scalar<E>>(p, k, stride, ncols, chunk)
}

/// The portable scalar kernels, available everywhere.
#[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
pub(crate) fn scalar<E: Float>() -> Kernels<E> {
    Kernels {
        name: "scalar",
        lanes: 1,
        block: block_scalar::<E>,
        rows: rows_scalar::<E>,
    }
}
