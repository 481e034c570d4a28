//! How the C allocator hands memory back, for training loops.
//!
//! A training update allocates and frees the same multi-megabyte buffers (activations, gradients) every step.
//! glibc's malloc serves blocks above its mmap threshold with a fresh `mmap` and unmaps them on free, and trims
//! the top of its heap past the trim threshold, so each step faults those pages in again (and the kernel
//! zeroes them). [`keep_freed_memory`] raises the mmap threshold to its maximum (32 MiB on 64-bit) and turns
//! trimming off, so freed buffers are reused from the heap. It changes only where memory comes from, never a
//! value; the price is that the process keeps its peak heap until it exits. On other C libraries it does
//! nothing.

/// The mmap threshold set: glibc's largest allowed value on 64-bit targets (`HEAP_MAX_SIZE / 2`).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD: libc::c_int = 32 << 20;

/// Keep freed memory in the process for reuse (once per process; later calls do nothing). Returns whether the
/// allocator accepted the settings.
pub fn keep_freed_memory() -> bool {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DONE.get_or_init(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        {
            // SAFETY: mallopt only changes malloc's tuning parameters; glibc serialises it with allocation.
            unsafe {
                libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                    && libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX) == 1
            }
        }
        #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
        {
            false
        }
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn glibc_accepts_the_settings() {
        let ok = super::keep_freed_memory();
        if cfg!(all(target_os = "linux", target_env = "gnu")) {
            assert!(ok, "mallopt refused the thresholds");
        } else {
            assert!(!ok);
        }
        // allocation still works, and a second call is a no-op
        let v = vec![1u8; 64 << 20];
        assert_eq!(v[v.len() - 1], 1);
        assert_eq!(super::keep_freed_memory(), ok);
    }
}
