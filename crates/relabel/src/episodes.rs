//! Trajectory boundaries from DSRL flags, and undiscounted suffix sums.

use rayon::prelude::*;

use crate::alloc::zeroed_f32;
use crate::error::{check_finite, check_len, Error, Result};

/// What to do with steps after the last terminal/timeout flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tail {
    /// Refuse the data (`Error::MissingTerminal`).
    Error,
    /// Drop those steps and report how many were dropped.
    Drop,
}

/// Offsets (`n_traj + 1` entries, `[0] == 0`, last == kept steps) of the trajectories that
/// end at a step whose `terminals` or `timeouts` flag is set, and the number of dropped
/// tail steps.
pub fn episode_offsets(
    terminals: &[bool],
    timeouts: &[bool],
    tail: Tail,
) -> Result<(Vec<i64>, usize)> {
    check_len("timeouts", terminals.len(), timeouts.len())?;
    let n = terminals.len();
    if n == 0 {
        return Err(Error::Empty { field: "terminals" });
    }
    // Flag positions per chunk in parallel, then concatenated in order.
    const CHUNK: usize = 1 << 16;
    let parts: Vec<Vec<i64>> = terminals
        .par_chunks(CHUNK)
        .zip(timeouts.par_chunks(CHUNK))
        .enumerate()
        .map(|(c, (te, to))| {
            let base = (c * CHUNK) as i64 + 1;
            te.iter()
                .zip(to)
                .enumerate()
                .filter(|(_, (&t, &o))| t | o)
                .map(|(i, _)| base + i as i64)
                .collect()
        })
        .collect();
    let mut offsets = Vec::with_capacity(1 + parts.iter().map(Vec::len).sum::<usize>());
    offsets.push(0i64);
    parts.iter().for_each(|p| offsets.extend_from_slice(p));
    let kept = *offsets.last().unwrap_or(&0) as usize;
    let n_tail = n - kept;
    if n_tail > 0 && tail == Tail::Error {
        return Err(Error::MissingTerminal {
            n_tail,
            first_index: kept,
        });
    }
    if offsets.len() < 2 {
        return Err(Error::Empty {
            field: "terminals/timeouts (no flagged trajectory end)",
        });
    }
    Ok((offsets, n_tail))
}

/// Check that `offsets` partitions `0..n` into non-empty, ordered trajectories.
pub fn validate_offsets(offsets: &[i64], n: usize) -> Result<()> {
    if offsets.len() < 2 {
        return Err(Error::BadOffsets {
            index: 0,
            reason: format!("need at least 2 entries, got {}", offsets.len()),
        });
    }
    if offsets[0] != 0 {
        return Err(Error::BadOffsets {
            index: 0,
            reason: format!("must be 0, got {}", offsets[0]),
        });
    }
    for i in 1..offsets.len() {
        if offsets[i] <= offsets[i - 1] {
            return Err(Error::BadOffsets {
                index: i,
                reason: format!(
                    "offsets must be strictly increasing (no empty trajectory): {} after {}",
                    offsets[i],
                    offsets[i - 1]
                ),
            });
        }
    }
    let last = offsets[offsets.len() - 1];
    if last != n as i64 {
        return Err(Error::BadOffsets {
            index: offsets.len() - 1,
            reason: format!("last offset must equal the number of steps {n}, got {last}"),
        });
    }
    Ok(())
}

/// Split `out` into the per-trajectory mutable slices given by (validated) `offsets`.
pub fn split_mut<'a, T>(mut out: &'a mut [T], offsets: &[i64]) -> Vec<&'a mut [T]> {
    let mut parts = Vec::with_capacity(offsets.len().saturating_sub(1));
    for w in offsets.windows(2) {
        let (head, rest) = out.split_at_mut((w[1] - w[0]) as usize);
        parts.push(head);
        out = rest;
    }
    parts
}

/// Suffix sum of one trajectory, accumulated back to front in f32 (OSRL's order, so the
/// result is bit-identical to its `discounted_cumsum(x, 1.0)`).
pub fn suffix_sum_into(values: &[f32], out: &mut [f32]) {
    let mut acc = 0.0f32;
    for (o, &v) in out.iter_mut().rev().zip(values.iter().rev()) {
        acc += v;
        *o = acc;
    }
}

/// Undiscounted returns-to-go of every step, trajectory by trajectory, in parallel.
pub fn returns_to_go(values: &[f32], offsets: &[i64]) -> Result<Vec<f32>> {
    validate_offsets(offsets, values.len())?;
    check_finite("values", values)?;
    Ok(suffix_sums(values, offsets))
}

/// [`returns_to_go`] without the checks, for callers that validated `offsets` and `values`.
pub(crate) fn suffix_sums(values: &[f32], offsets: &[i64]) -> Vec<f32> {
    let mut out = zeroed_f32(values.len());
    split_mut(&mut out, offsets)
        .into_par_iter()
        .zip(offsets.par_windows(2))
        .for_each(|(o, w)| suffix_sum_into(&values[w[0] as usize..w[1] as usize], o));
    out
}

/// Discounted returns-to-go Σ_k γ^k v_{t+k} of every step within its trajectory,
/// accumulated back to front in f64 (the critic-unit conversion divides by them).
pub fn discounted_returns_to_go(values: &[f32], offsets: &[i64], gamma: f64) -> Result<Vec<f64>> {
    validate_offsets(offsets, values.len())?;
    check_finite("values", values)?;
    if !(gamma.is_finite() && gamma > 0.0 && gamma <= 1.0) {
        return Err(Error::InvalidOption {
            name: "gamma",
            reason: format!("must be in (0, 1], got {gamma}"),
        });
    }
    let mut out = vec![0.0f64; values.len()];
    split_mut(&mut out, offsets)
        .into_par_iter()
        .zip(offsets.par_windows(2))
        .for_each(|(o, w)| {
            let mut acc = 0.0f64;
            let part = &values[w[0] as usize..w[1] as usize];
            for (o, &v) in o.iter_mut().rev().zip(part.iter().rev()) {
                acc = v as f64 + gamma * acc;
                *o = acc;
            }
        });
    Ok(out)
}

/// Trajectory lengths from offsets.
pub fn lengths(offsets: &[i64]) -> Vec<i64> {
    offsets.windows(2).map(|w| w[1] - w[0]).collect()
}
