//! Process-wide allocator settings for the refinement workload.

/// Keeps freed memory in the process instead of handing it back to the kernel at once.
/// A refinement allocates and frees megabyte-sized buffers in every layer; with glibc's
/// defaults each one is mapped afresh and its pages faulted in again, which cost about
/// a quarter of the paper preset's latency on two cores. Call it first thing in `main`
/// (the `georef` binary and the model benchmark do); a no-op where the allocator is not
/// glibc's.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes two allocator thresholds (it takes the allocator's
    // own lock); no memory is touched.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
