//! One error type for the whole core. No PyO3 here: the bindings map it to
//! `cqdt.InvalidDatasetError`, and `cargo test` needs no Python.

use std::fmt;

/// Everything that can be wrong with the data or options handed to the core.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// Two arrays that must have the same length do not.
    Length {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    /// A NaN or infinity in a value array.
    NonFinite { field: &'static str, index: usize },
    /// Steps after the last terminal/timeout flag (with `Tail::Error`).
    MissingTerminal { n_tail: usize, first_index: usize },
    /// No steps, or no complete trajectory.
    Empty { field: &'static str },
    /// Offsets are not a valid partition of `0..n`.
    BadOffsets { index: usize, reason: String },
    /// An option out of its domain (K < 1, negative sample count, ...).
    InvalidOption { name: &'static str, reason: String },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Length {
                field,
                expected,
                got,
            } => write!(f, "{field}: expected length {expected}, got {got}"),
            Error::NonFinite { field, index } => {
                write!(f, "{field}: non-finite value (NaN or inf) at index {index}")
            }
            Error::MissingTerminal {
                n_tail,
                first_index,
            } => write!(
                f,
                "terminals/timeouts: {n_tail} step(s) from index {first_index} follow the last \
                 terminal or timeout flag (missing final flag); pass tail=\"drop\" to drop them"
            ),
            Error::Empty { field } => write!(f, "{field}: empty (no steps or no trajectories)"),
            Error::BadOffsets { index, reason } => write!(f, "offsets[{index}]: {reason}"),
            Error::InvalidOption { name, reason } => write!(f, "{name}: {reason}"),
        }
    }
}

impl std::error::Error for Error {}

/// Result alias of the core.
pub type Result<T> = std::result::Result<T, Error>;

/// Fail with `Error::Length` unless `got == expected`.
pub fn check_len(field: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::Length {
            field,
            expected,
            got,
        })
    }
}

/// The number of rows of `row_len` in a flat array of `len`; errors (naming the row-length
/// option `name`) unless `row_len >= 1` divides `len`.
pub fn check_rows(name: &'static str, len: usize, row_len: usize) -> Result<usize> {
    if row_len == 0 || !len.is_multiple_of(row_len) {
        return Err(Error::InvalidOption {
            name,
            reason: format!("row length must be >= 1 and divide the length {len}, got {row_len}"),
        });
    }
    Ok(len / row_len)
}

/// Index of the first NaN/inf in `values`, scanning chunks in parallel (None if all finite).
pub fn find_non_finite(values: &[f32]) -> Option<usize> {
    use rayon::prelude::*;
    const EXP: u32 = 0x7f80_0000;
    const CHUNK: usize = 1 << 16;
    values
        .par_chunks(CHUNK)
        .enumerate()
        .filter(|(_, c)| !c.iter().fold(true, |ok, v| ok & (v.to_bits() & EXP != EXP)))
        .map(|(i, c)| i * CHUNK + c.iter().position(|v| !v.is_finite()).unwrap_or(0))
        .min()
}

/// Fail with the first non-finite index of `values` (a parallel, vectorised scan).
pub fn check_finite(field: &'static str, values: &[f32]) -> Result<()> {
    match find_non_finite(values) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite { field, index }),
    }
}
