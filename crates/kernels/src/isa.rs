//! Which instruction set the training kernels run on, decided once and overridable.
//!
//! Every kernel has a portable loop and, on x86-64, an AVX-512 one compiled with
//! [`AVX512_FEATURES`]. The AVX-512 loop runs only when the CPU reports every one of those
//! features and the process has not forced the portable path, so a CPU with AVX-512F but
//! without, say, VL never executes an instruction it lacks.
//!
//! The portable path is forced by the environment variable `CQDT_KERNELS=portable` (read
//! once, at the first kernel call) or by [`force_portable`]. The two paths round
//! differently, so forcing the portable one makes an AVX-512 machine compute what an
//! AVX2-only machine computes: that is how the test suite checks both on one machine.

use std::sync::atomic::{AtomicU8, Ordering};

/// The target features the AVX-512 kernels are compiled with (`#[target_feature]`), in
/// the spelling of `is_x86_feature_detected!` and of /proc/cpuinfo.
pub const AVX512_FEATURES: [&str; 4] = ["avx512f", "avx512dq", "avx512bw", "avx512vl"];

/// The environment variable that selects the kernel path: `auto` (default) or `portable`.
pub const ENV_VAR: &str = "CQDT_KERNELS";

/// The loops a kernel runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelPath {
    /// 512-bit vector loops (needs every feature in [`AVX512_FEATURES`]).
    Avx512,
    /// Plain Rust loops, compiled for the baseline target.
    Portable,
}

impl KernelPath {
    /// The path's name as the Python side reports it.
    pub fn name(self) -> &'static str {
        match self {
            KernelPath::Avx512 => "avx512",
            KernelPath::Portable => "portable",
        }
    }
}

const UNSET: u8 = 0;
const AUTO: u8 = 1;
const PORTABLE: u8 = 2;

static CHOICE: AtomicU8 = AtomicU8::new(UNSET);

/// Whether this CPU has every feature the AVX-512 kernels are compiled for.
pub fn cpu_has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether a `CQDT_KERNELS` value forces the portable path. Unknown values are left to
/// the Python side, which rejects them before any kernel runs; here they mean `auto`.
pub fn env_forces_portable(value: Option<&str>) -> bool {
    matches!(value.map(str::trim), Some(v) if v.eq_ignore_ascii_case("portable"))
}

fn forced() -> bool {
    match CHOICE.load(Ordering::Relaxed) {
        UNSET => {
            let portable = env_forces_portable(std::env::var(ENV_VAR).ok().as_deref());
            // A concurrent force_portable wins over the environment.
            let _ = CHOICE.compare_exchange(
                UNSET,
                if portable { PORTABLE } else { AUTO },
                Ordering::Relaxed,
                Ordering::Relaxed,
            );
            CHOICE.load(Ordering::Relaxed) == PORTABLE
        }
        c => c == PORTABLE,
    }
}

/// Force the portable path (`true`) or go back to run-time detection (`false`) for the
/// whole process, overriding `CQDT_KERNELS`. Results of a call already running are not
/// affected; every kernel call reads the choice once.
pub fn force_portable(portable: bool) {
    CHOICE.store(if portable { PORTABLE } else { AUTO }, Ordering::Relaxed);
}

/// The path the kernels take now.
pub fn active() -> KernelPath {
    if !forced() && cpu_has_avx512() {
        KernelPath::Avx512
    } else {
        KernelPath::Portable
    }
}

/// Whether the AVX-512 loops run (the per-call dispatch test of every kernel).
#[inline]
pub(crate) fn use_avx512() -> bool {
    active() == KernelPath::Avx512
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_values() {
        assert!(env_forces_portable(Some("portable")));
        assert!(env_forces_portable(Some(" Portable ")));
        assert!(!env_forces_portable(Some("auto")));
        assert!(!env_forces_portable(Some("")));
        assert!(!env_forces_portable(None));
    }

    #[test]
    fn detection_needs_every_compiled_feature() {
        #[cfg(target_arch = "x86_64")]
        {
            let each = [
                std::arch::is_x86_feature_detected!("avx512f"),
                std::arch::is_x86_feature_detected!("avx512dq"),
                std::arch::is_x86_feature_detected!("avx512bw"),
                std::arch::is_x86_feature_detected!("avx512vl"),
            ];
            assert_eq!(cpu_has_avx512(), each.iter().all(|&f| f));
        }
        #[cfg(not(target_arch = "x86_64"))]
        assert!(!cpu_has_avx512());
    }

    #[test]
    fn forcing_the_portable_path() {
        // The only test that changes the process-wide choice; it restores the one it found.
        let was_forced = forced();
        force_portable(true);
        assert_eq!(active(), KernelPath::Portable);
        assert!(!use_avx512());
        force_portable(false);
        let expected = if cpu_has_avx512() {
            KernelPath::Avx512
        } else {
            KernelPath::Portable
        };
        assert_eq!(active(), expected);
        force_portable(was_forced);
    }
}
