//! cqdt-relabel: the hot data paths of CQDT (Constrained Q-learning Decision Transformer).
//!
//! * [`episodes`]: DSRL flags → trajectory offsets; undiscounted returns-to-go.
//! * [`relabel`]: Algorithm 2 (joint RTG/CTG relabeling), Ablation 1, QDT, the optional
//!   floor under the cost critic; κ selection.
//! * [`pareto`]: PF(κ) queries and the paper's Algorithm 4; [`near_pf`]: Algorithm 4 with
//!   τ* drawn from the δ-band under the frontier (a deviation); [`osrl_pf`]: OSRL's variant.
//! * [`windows`]: Algorithm 5 consistent K-windows; [`sampler`]: parallel batch gather.
//!
//! The trainer's fused kernels are another crate (`cqdt-kernels`); what both need (the
//! error type, the RNG streams, the thread pools) is `cqdt-common`, re-exported here. The
//! core is plain Rust, so `cargo test` needs no Python; `crates/python` binds it.

pub mod alloc;
pub mod episodes;
pub mod label;
pub mod near_pf;
pub mod osrl_pf;
pub mod pareto;
pub mod relabel;
pub mod sampler;
pub mod windows;

pub use cqdt_common::{error, pool, rng};
pub use error::{Error, Result};
