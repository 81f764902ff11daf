//! Large output buffers backed by transparent huge pages where the kernel offers them.
//!
//! At 1024² a simulation writes ~84 MB of fresh memory (order, measurements, reference rows,
//! the two coefficient vectors that become the images). With 4 KiB pages that is ~21 000 page
//! faults, which on the shared machine this was tuned on cost more than all the arithmetic;
//! 2 MiB pages cut the fault count 512-fold. Linux only, and only a hint: where transparent huge
//! pages are disabled (or another OS) nothing changes.

/// Buffers smaller than this are left alone (a huge page is 2 MiB).
const MIN_BYTES: usize = 4 << 20;

/// Ask for huge pages over the untouched capacity of `v` (call before writing it).
pub(crate) fn advise_huge_pages<T>(v: &mut Vec<T>) {
    let bytes = v.capacity() * std::mem::size_of::<T>();
    if bytes < MIN_BYTES {
        return;
    }
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        const MADV_HUGEPAGE: i32 = 14;
        extern "C" {
            fn madvise(addr: *mut std::ffi::c_void, len: usize, advice: i32) -> i32;
        }
        let start = v.as_mut_ptr() as usize;
        let first = start.div_ceil(HUGE) * HUGE;
        let end = (start + bytes) / HUGE * HUGE;
        if end > first {
            // SAFETY: the range lies inside `v`'s own allocation; MADV_HUGEPAGE only changes
            // the page size the kernel backs it with, never its contents. Failure (e.g. THP
            // compiled out) is harmless and ignored.
            #[allow(unsafe_code)]
            unsafe {
                madvise(first as *mut std::ffi::c_void, end - first, MADV_HUGEPAGE);
            }
        }
    }
}
