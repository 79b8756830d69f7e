//! cqdt-kernels: the fused CPU kernels of the CDT trainer, called from
//! `cqdt.models.fast_ops` through `cqdt._kernels`.
//!
//! * [`masks`]: dropout (and dropout plus residual) with counter-based masks, float32 and
//!   bf16; [`softmax`]: attention softmax fused with its dropout, and the backward pass;
//!   [`layernorm`]: LayerNorm forward and backward.
//! * [`isa`] picks their AVX-512 or portable loops (`CQDT_KERNELS=portable` forces the
//!   latter); [`team`] runs them on the host's OpenMP team when it can find one.
//!
//! Results never depend on the thread count or on which loops run: every mask comes from
//! a `(seed, row, lane)` stream, and each row is reduced in one fixed order.

pub mod isa;
pub mod layernorm;
pub mod masks;
#[cfg(target_arch = "x86_64")]
mod simd;
pub mod softmax;
pub mod team;

pub use cqdt_common::{error, pool, rng};
