//! Allocator settings for the CPU backends.
//!
//! A training step allocates and frees hundreds of tensors of 1-40 MB. With
//! glibc's default settings many of them are fresh `mmap`s, returned to the
//! system on free, so every operation pays page faults on its output; with
//! these settings the heap keeps them. Measured (2 cores, flex): the
//! decoder-path step at B = 32 from ~690 ms to ~480 ms, a `[12.5k, 22] x
//! [22, 384]` matmul from 30 ms to 13 ms (`examples/profile_ops.rs`,
//! docs/benchmarks.md). The cost: freed memory stays with the process.

/// Tunes the process allocator for tensor work: call once at the start of
/// `main`, before other threads start. A no-op where the allocator is not
/// glibc's.
pub fn tune_allocator_for_tensors() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[allow(unsafe_code)]
    // SAFETY: `mallopt` only sets glibc malloc parameters (values in range);
    // it is thread-safe and has no memory-safety preconditions.
    unsafe {
        // Blocks up to 32 MB (glibc's maximum) come from the heap, not mmap.
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        // Never give freed heap top back to the system, grow it 256 MB at a time.
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_TOP_PAD, 256 << 20);
    }
}
