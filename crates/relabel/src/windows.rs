//! Algorithm 5: K-length windows whose RTG/CTG are consistent with their rewards/costs.
//!
//! Convention: a window starting at step `s` of a trajectory of length L covers
//! n = min(K, L − s) valid steps s … s+n−1, left-aligned in the K slots and followed by
//! K − n zero pads (mask 0). Its last valid RTG/CTG is the trajectory's label at s+n−1;
//! earlier entries are rebuilt backwards: R[i] = r[i] + R[i+1], C[i] = c[i] + C[i+1].

use rayon::prelude::*;

use crate::episodes::validate_offsets;
use crate::error::{check_finite, check_len, Error, Result};

/// Fill the first `rewards.len()` slots of `out_r`/`out_c` backwards from the last labels.
pub fn fill_consistent(
    rewards: &[f32],
    costs: &[f32],
    last_r: f32,
    last_c: f32,
    out_r: &mut [f32],
    out_c: &mut [f32],
) {
    let n = rewards.len();
    if n == 0 {
        return;
    }
    out_r[n - 1] = last_r;
    out_c[n - 1] = last_c;
    for i in (0..n - 1).rev() {
        out_r[i] = rewards[i] + out_r[i + 1];
        out_c[i] = costs[i] + out_c[i + 1];
    }
}

/// Check K ≥ 1.
pub fn check_k(k: usize) -> Result<()> {
    if k == 0 {
        Err(Error::InvalidOption {
            name: "K (context_len)",
            reason: "must be >= 1".into(),
        })
    } else if k > MAX_K {
        Err(Error::InvalidOption {
            name: "K (context_len)",
            reason: format!("{k} is more than the limit of {MAX_K} steps"),
        })
    } else {
        Ok(())
    }
}

/// The longest window: 2^20 steps, far beyond any episode (DSRL's are at most 1000), and
/// small enough that `B × K` sizes stay allocatable errors, not aborts.
pub const MAX_K: usize = 1 << 20;

/// The most elements one windows output may hold (2^30 float32, 4 GiB).
pub const MAX_WINDOW_ELEMENTS: usize = 1 << 30;

/// `B × K` within [`MAX_WINDOW_ELEMENTS`], as an error naming both otherwise.
pub fn check_batch(b: usize, k: usize) -> Result<()> {
    match b.checked_mul(k) {
        Some(n) if n <= MAX_WINDOW_ELEMENTS => Ok(()),
        _ => Err(Error::InvalidOption {
            name: "batch size x K",
            reason: format!("{b} x {k} is more than the limit of {MAX_WINDOW_ELEMENTS}"),
        }),
    }
}

/// Consistent windows for global start indices; returns (rtg, ctg, mask), each B×K row-major.
pub fn consistent_windows(
    rewards: &[f32],
    costs: &[f32],
    rtg: &[f32],
    ctg: &[f32],
    offsets: &[i64],
    starts: &[i64],
    k: usize,
) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
    check_k(k)?;
    check_batch(starts.len(), k)?;
    let n = rewards.len();
    for (name, len) in [
        ("costs", costs.len()),
        ("rtg", rtg.len()),
        ("ctg", ctg.len()),
    ] {
        check_len(name, n, len)?;
    }
    validate_offsets(offsets, n)?;
    for (name, v) in [
        ("rewards", rewards),
        ("costs", costs),
        ("rtg", rtg),
        ("ctg", ctg),
    ] {
        check_finite(name, v)?;
    }
    if let Some(b) = starts.iter().position(|&s| s < 0 || s as usize >= n) {
        return Err(Error::InvalidOption {
            name: "starts",
            reason: format!("starts[{b}] = {} is outside 0..{n}", starts[b]),
        });
    }
    let b = starts.len();
    let mut out_r = vec![0.0f32; b * k];
    let mut out_c = vec![0.0f32; b * k];
    let mut mask = vec![0.0f32; b * k];
    (
        out_r.par_chunks_mut(k),
        out_c.par_chunks_mut(k),
        mask.par_chunks_mut(k),
    )
        .into_par_iter()
        .zip(starts.par_iter())
        .for_each(|((o_r, o_c, m), &s)| {
            let s = s as usize;
            let traj = offsets.partition_point(|&o| o as usize <= s) - 1;
            let end = offsets[traj + 1] as usize;
            let len = k.min(end - s);
            let last = s + len - 1;
            fill_consistent(
                &rewards[s..s + len],
                &costs[s..s + len],
                rtg[last],
                ctg[last],
                o_r,
                o_c,
            );
            m[..len].iter_mut().for_each(|v| *v = 1.0);
        });
    Ok((out_r, out_c, mask))
}
