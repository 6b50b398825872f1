//! Run-time dispatch of the per-epoch matrix kernels to an AVX2 build of the
//! same source (x86-64 only; the default build targets the x86-64 baseline,
//! SSE2, so its vector loops are 2 doubles wide).
//!
//! Only `avx2` (and the `avx` it implies) is enabled, never `fma`, and
//! rustc does not contract `a * b + c` into a fused multiply-add: every
//! operation is the same IEEE-754 operation on the same operands in the
//! same order, only 4 lanes wide instead of 2, so the results are the same
//! bits (tests in the kernels' modules compare both builds bit for bit).

/// True when the kernels run their AVX2 build (the CPU has AVX2 and
/// `RAILNAV_NO_AVX2` was not set at the first call; std caches the CPU
/// check, the environment is read once).
#[inline]
pub fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::sync::atomic::{AtomicU8, Ordering};
        // 0 = not yet decided, 1 = off, 2 = on
        static STATE: AtomicU8 = AtomicU8::new(0);
        match STATE.load(Ordering::Relaxed) {
            2 => true,
            1 => false,
            _ => {
                let on = std::arch::is_x86_feature_detected!("avx2")
                    && std::env::var_os("RAILNAV_NO_AVX2").is_none();
                STATE.store(if on { 2 } else { 1 }, Ordering::Relaxed);
                on
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `dispatch!(kernel_avx2, kernel_body, args...)`: calls the AVX2 build
/// `kernel_avx2(args)` when [`avx2`] says so, else `kernel_body(args)`.
macro_rules! dispatch {
    ($wide:expr, $body:expr, $($arg:expr),*) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if $crate::nav::simd::avx2() {
                // SAFETY: the CPU supports AVX2 (checked at run time by
                // `simd::avx2`), the only requirement of the
                // `#[target_feature(enable = "avx2")]` function.
                unsafe { ($wide)($($arg),*) }
            } else {
                ($body)($($arg),*)
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            ($body)($($arg),*)
        }
    }};
}
pub(crate) use dispatch;
