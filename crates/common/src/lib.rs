//! cqdt-common: the few pieces the data path (`cqdt-relabel`) and the training kernels
//! (`cqdt-kernels`) both need, so that neither crate depends on the other.
//!
//! * [`error`]: one error type for bad input, with the length and finiteness checks.
//! * [`rng`]: SplitMix64 streams keyed by `(seed, a, b)`, so results do not depend on the
//!   thread count.
//! * [`pool`]: rayon pools of a requested size, built once and reused.

pub mod error;
pub mod pool;
pub mod rng;

pub use error::{Error, Result};
