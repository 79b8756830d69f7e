//! cqdt-relabel: the hot data paths of CQDT (Constrained Q-learning Decision Transformer).
//!
//! * [`episodes`]: DSRL flags → trajectory offsets; undiscounted returns-to-go.
//! * [`relabel`]: Algorithm 2 (joint RTG/CTG relabeling), Ablation 1, QDT; κ selection.
//! * [`pareto`]: PF(κ) queries and the paper's Algorithm 4; [`osrl_pf`]: OSRL's variant.
//! * [`windows`]: Algorithm 5 consistent K-windows; [`sampler`]: parallel batch gather.
//! * [`masks`], [`softmax`]: fused dropout and attention softmax for the CDT trainer;
//!   [`team`] runs them on the host's OpenMP threads, [`isa`] picks their AVX-512 or
//!   portable loops.
//!
//! The core is plain Rust (no PyO3), so `cargo test` needs no Python; the `python`
//! feature adds the thin bindings in `python/`.

pub mod alloc;
pub mod episodes;
pub mod error;
pub mod isa;
pub mod label;
pub mod layernorm;
pub mod masks;
pub mod osrl_pf;
pub mod pareto;
pub mod pool;
pub mod relabel;
pub mod rng;
pub mod sampler;
#[cfg(target_arch = "x86_64")]
mod simd;
pub mod softmax;
pub mod team;
pub mod windows;

#[cfg(feature = "python")]
mod python;

pub use error::{Error, Result};
