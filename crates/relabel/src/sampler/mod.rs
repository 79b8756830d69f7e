//! Batch gather for the sequence sampler: draw (trajectory, start) per window from a
//! per-window random stream, then copy states/actions and rebuild consistent RTG/CTG
//! straight into the batch buffers, in parallel.

use rayon::prelude::*;

use crate::error::{check_len, Error, Result};
use crate::rng::Rng;
use crate::windows::{check_k, fill_consistent};

mod index;
pub use index::{Index, StepData};

/// Per-step arrays of the base dataset plus the concatenated label sets.
#[derive(Debug, Clone, Copy)]
pub struct Steps<'a> {
    pub obs: &'a [f32],
    pub obs_dim: usize,
    pub act: &'a [f32],
    pub act_dim: usize,
    pub rewards: &'a [f32],
    pub costs: &'a [f32],
    /// Raw trajectory offsets into the step arrays.
    pub offsets: &'a [i64],
    /// RTG/CTG label sets back to back (original, relabeled, ...).
    pub rtg_labels: &'a [f32],
    pub ctg_labels: &'a [f32],
}

/// The output trajectories: which raw trajectory, where its labels start, and its shift.
#[derive(Debug, Clone, Copy)]
pub struct Table<'a> {
    pub source: &'a [i64],
    pub label_start: &'a [i64],
    pub delta_rtg: &'a [f32],
    pub delta_ctg: &'a [f32],
}

/// Where a window may start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowMode {
    /// Paper's Algorithm 5: full windows only (start ≤ L − K); start 0 when L < K.
    Full,
    /// OSRL: start uniform over 0..L, partial windows right-padded.
    Osrl,
}

/// Mutable batch buffers, all row-major with B rows. `rewards` and `episode_cost` are
/// optional: a trainer whose loss reads neither (CDT's) does not pay for their copies.
pub struct Batch<'a> {
    pub states: &'a mut [f32],
    pub actions: &'a mut [f32],
    pub rtg: &'a mut [f32],
    pub ctg: &'a mut [f32],
    pub rewards: Option<&'a mut [f32]>,
    pub costs: &'a mut [f32],
    pub timesteps: &'a mut [i64],
    pub mask: &'a mut [f32],
    pub episode_cost: Option<&'a mut [f32]>,
}

/// Windows per parallel task, and how far ahead of the copy the prefetches run.
const GROUP: usize = 32;
const AHEAD: usize = 4;

/// One window's slice of every batch buffer.
struct Window<'a> {
    states: &'a mut [f32],
    actions: &'a mut [f32],
    rtg: &'a mut [f32],
    ctg: &'a mut [f32],
    rewards: Option<&'a mut [f32]>,
    costs: &'a mut [f32],
    timesteps: &'a mut [i64],
    mask: &'a mut [f32],
    episode_cost: Option<&'a mut f32>,
}

/// Where one drawn window lives: table row `j`, start step `start` within the trajectory,
/// global first step `g`, `n` valid steps, and the row's first label index `lab`. Located
/// once per window, for both the prefetch and the copy.
#[derive(Clone, Copy, Default)]
struct Span {
    j: usize,
    start: usize,
    g: usize,
    n: usize,
    lab: usize,
}

fn locate(steps: &Steps<'_>, table: &Table<'_>, k: usize, (j, start): (usize, usize)) -> Span {
    let src = table.source[j] as usize;
    let base = steps.offsets[src] as usize;
    let len = steps.offsets[src + 1] as usize - base;
    Span {
        j,
        start,
        g: base + start,
        n: k.min(len - start),
        lab: table.label_start[j] as usize,
    }
}

/// Copy the window at `span` into `out`: states, actions, rewards, costs, Algorithm 5's
/// consistent RTG/CTG, timesteps and mask, right-padded with zeros.
fn fill_window(steps: &Steps<'_>, table: &Table<'_>, span: Span, out: Window<'_>) {
    let (s_dim, a_dim) = (steps.obs_dim, steps.act_dim);
    let Span {
        j,
        start,
        g,
        n,
        lab,
    } = span;
    let (dr, dc) = (table.delta_rtg[j], table.delta_ctg[j]);
    out.states[..n * s_dim].copy_from_slice(&steps.obs[g * s_dim..(g + n) * s_dim]);
    out.states[n * s_dim..].fill(0.0);
    out.actions[..n * a_dim].copy_from_slice(&steps.act[g * a_dim..(g + n) * a_dim]);
    out.actions[n * a_dim..].fill(0.0);
    if let Some(rewards) = out.rewards {
        rewards[..n].copy_from_slice(&steps.rewards[g..g + n]);
        rewards[n..].fill(0.0);
    }
    out.costs[..n].copy_from_slice(&steps.costs[g..g + n]);
    out.costs[n..].fill(0.0);
    let last = lab + start + n - 1;
    fill_consistent(
        &steps.rewards[g..g + n],
        &steps.costs[g..g + n],
        steps.rtg_labels[last] + dr,
        steps.ctg_labels[last] + dc,
        out.rtg,
        out.ctg,
    );
    out.rtg[n..].fill(0.0);
    out.ctg[n..].fill(0.0);
    for (i, t) in out.timesteps.iter_mut().enumerate() {
        *t = (start + i) as i64;
    }
    out.mask[..n].fill(1.0);
    out.mask[n..].fill(0.0);
    if let Some(episode_cost) = out.episode_cost {
        *episode_cost = steps.ctg_labels[lab] + dc;
    }
}

/// Hint the cache lines `fill_window` will read for the window at `span`; a no-op off x86.
#[inline(always)]
fn prefetch_window(steps: &Steps<'_>, span: Span) {
    let Span {
        start, g, n, lab, ..
    } = span;
    prefetch(&steps.obs[g * steps.obs_dim..(g + n) * steps.obs_dim]);
    prefetch(&steps.act[g * steps.act_dim..(g + n) * steps.act_dim]);
    prefetch(&steps.rewards[g..g + n]);
    prefetch(&steps.costs[g..g + n]);
    prefetch(&steps.rtg_labels[lab + start + n - 1..lab + start + n]);
    prefetch(&steps.ctg_labels[lab + start + n - 1..lab + start + n]);
    prefetch(&steps.ctg_labels[lab..lab + 1]);
}

#[inline(always)]
fn prefetch(span: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    for line in (0..span.len()).step_by(16) {
        // SAFETY: prefetching is a hint; the address is inside `span`.
        unsafe {
            std::arch::x86_64::_mm_prefetch(
                span.as_ptr().add(line).cast::<i8>(),
                std::arch::x86_64::_MM_HINT_T0,
            )
        };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = span;
}

/// Check the table against the step arrays once, so sampling never indexes out of range.
pub fn validate(steps: &Steps<'_>, table: &Table<'_>) -> Result<()> {
    let n = steps.rewards.len();
    if steps.obs_dim == 0 || steps.act_dim == 0 {
        return Err(Error::InvalidOption {
            name: "observations/actions",
            reason: "need at least one observation and one action dimension".into(),
        });
    }
    check_len("obs (N * obs_dim)", n * steps.obs_dim, steps.obs.len())?;
    check_len("actions (N * act_dim)", n * steps.act_dim, steps.act.len())?;
    check_len("costs", n, steps.costs.len())?;
    check_len("ctg_labels", steps.rtg_labels.len(), steps.ctg_labels.len())?;
    crate::episodes::validate_offsets(steps.offsets, n)?;
    let t = table.source.len();
    check_len("label_start", t, table.label_start.len())?;
    check_len("delta_rtg", t, table.delta_rtg.len())?;
    check_len("delta_ctg", t, table.delta_ctg.len())?;
    if t == 0 {
        return Err(Error::Empty {
            field: "trajectory table",
        });
    }
    let n_raw = steps.offsets.len() - 1;
    for j in 0..t {
        let s = table.source[j];
        if s < 0 || s as usize >= n_raw {
            return Err(Error::InvalidOption {
                name: "source",
                reason: format!("table row {j}: raw trajectory {s} outside 0..{n_raw}"),
            });
        }
        let len = steps.offsets[s as usize + 1] - steps.offsets[s as usize];
        let ls = table.label_start[j];
        if ls < 0 || (ls + len) as usize > steps.rtg_labels.len() {
            return Err(Error::InvalidOption {
                name: "label_start",
                reason: format!(
                    "table row {j}: labels {ls}..{} outside the label arrays",
                    ls + len
                ),
            });
        }
    }
    Ok(())
}

/// Cumulative weights for O(log n) draws; errors on negative/non-finite or all-zero weights.
pub fn build_cdf(weights: &[f64]) -> Result<Vec<f64>> {
    if weights.is_empty() {
        return Err(Error::Empty { field: "weights" });
    }
    let mut total = 0.0;
    let mut cdf = Vec::with_capacity(weights.len());
    for (i, &w) in weights.iter().enumerate() {
        if !w.is_finite() || w < 0.0 {
            return Err(Error::InvalidOption {
                name: "weights",
                reason: format!("weights[{i}] = {w} must be finite and >= 0"),
            });
        }
        total += w;
        cdf.push(total);
    }
    if total <= 0.0 {
        return Err(Error::InvalidOption {
            name: "weights",
            reason: "all sampling weights are zero".into(),
        });
    }
    Ok(cdf)
}

/// Draw the (table row, start step within the trajectory) of window `b` of batch `batch`.
pub fn draw(
    steps: &Steps<'_>,
    table: &Table<'_>,
    cdf: Option<&[f64]>,
    k: usize,
    mode: WindowMode,
    seed: u64,
    batch: u64,
    b: u64,
) -> (usize, usize) {
    let mut rng = Rng::stream(seed, batch, b);
    let j = match cdf {
        Some(c) => {
            let u = rng.uniform() * c[c.len() - 1];
            c.partition_point(|&x| x <= u).min(c.len() - 1)
        }
        None => rng.below(table.source.len() as u64) as usize,
    };
    let src = table.source[j] as usize;
    let len = (steps.offsets[src + 1] - steps.offsets[src]) as usize;
    let span = match mode {
        WindowMode::Full => len.saturating_sub(k) + 1,
        WindowMode::Osrl => len,
    };
    (j, rng.below(span as u64) as usize)
}

/// Fill a whole batch (B = `out.mask.len() / k`) in parallel. Deterministic in
/// (seed, batch) for any thread count. Validates the table first (one pass over it); a
/// sampler that draws many batches from one table checks it once instead ([`Index`]).
pub fn sample_batch(
    steps: &Steps<'_>,
    table: &Table<'_>,
    cdf: Option<&[f64]>,
    k: usize,
    mode: WindowMode,
    seed: u64,
    batch: u64,
    out: Batch<'_>,
) -> Result<()> {
    check_k(k)?;
    // Cheap (one pass over the trajectory table, not the steps), and what makes the gather
    // safe whoever calls it: no index below can leave its array.
    validate(steps, table)?;
    if let Some(c) = cdf {
        check_len("weights", table.source.len(), c.len())?;
    }
    gather(steps, table, cdf, k, mode, seed, batch, out)
}

/// The parallel gather behind [`sample_batch`] and [`Index::sample`]; `steps` and `table`
/// are valid (checked by the caller), `cdf` has one entry per table row.
fn gather(
    steps: &Steps<'_>,
    table: &Table<'_>,
    cdf: Option<&[f64]>,
    k: usize,
    mode: WindowMode,
    seed: u64,
    batch: u64,
    out: Batch<'_>,
) -> Result<()> {
    let (s_dim, a_dim) = (steps.obs_dim, steps.act_dim);
    let bsz = out.mask.len() / k;
    check_len("mask buffer (B * K)", bsz * k, out.mask.len())?;
    check_len("states buffer", bsz * k * s_dim, out.states.len())?;
    check_len("actions buffer", bsz * k * a_dim, out.actions.len())?;
    for (name, len) in [
        ("returns_to_go buffer", out.rtg.len()),
        ("costs_to_go buffer", out.ctg.len()),
        ("costs buffer", out.costs.len()),
    ] {
        check_len(name, bsz * k, len)?;
    }
    if let Some(r) = &out.rewards {
        check_len("rewards buffer", bsz * k, r.len())?;
    }
    check_len("timesteps buffer", bsz * k, out.timesteps.len())?;
    if let Some(e) = &out.episode_cost {
        check_len("episode_cost buffer", bsz, e.len())?;
    }
    // Windows go in groups: all draws of a group first, then each window is copied while
    // the rows of the window `AHEAD` places on are prefetched, so the random reads of
    // several windows are in flight at once instead of one window's at a time.
    let g = GROUP;
    let groups = bsz.div_ceil(g);
    // The optional buffers, cut into the same groups (None per group when absent).
    let rw = optional_chunks(out.rewards, g * k, groups);
    let ec = optional_chunks(out.episode_cost, g, groups);
    (
        out.states.par_chunks_mut(g * k * s_dim),
        out.actions.par_chunks_mut(g * k * a_dim),
        out.rtg.par_chunks_mut(g * k),
        out.ctg.par_chunks_mut(g * k),
        rw,
        out.costs.par_chunks_mut(g * k),
        out.timesteps.par_chunks_mut(g * k),
        out.mask.par_chunks_mut(g * k),
        ec,
    )
        .into_par_iter()
        .enumerate()
        .for_each(|(gi, (st, ac, rt, ct, mut rw, cs, ts, mk, mut ec))| {
            let mut spans = [Span::default(); GROUP];
            let here = mk.len() / k;
            for (w, sp) in spans[..here].iter_mut().enumerate() {
                let d = draw(steps, table, cdf, k, mode, seed, batch, (gi * g + w) as u64);
                *sp = locate(steps, table, k, d);
            }
            for w in 0..here {
                if w + AHEAD < here {
                    prefetch_window(steps, spans[w + AHEAD]);
                }
                let rows = |x: usize| w * k * x..(w + 1) * k * x;
                fill_window(
                    steps,
                    table,
                    spans[w],
                    Window {
                        states: &mut st[rows(s_dim)],
                        actions: &mut ac[rows(a_dim)],
                        rtg: &mut rt[rows(1)],
                        ctg: &mut ct[rows(1)],
                        rewards: rw.as_deref_mut().map(|r| &mut r[rows(1)]),
                        costs: &mut cs[rows(1)],
                        timesteps: &mut ts[rows(1)],
                        mask: &mut mk[rows(1)],
                        episode_cost: ec.as_deref_mut().map(|e| &mut e[w]),
                    },
                );
            }
        });
    Ok(())
}

/// `buffer` in chunks of `size` (one per group), or `groups` Nones when it is absent.
fn optional_chunks(
    buffer: Option<&mut [f32]>,
    size: usize,
    groups: usize,
) -> Vec<Option<&mut [f32]>> {
    match buffer {
        Some(b) => b.chunks_mut(size).map(Some).collect(),
        None => (0..groups).map(|_| None).collect(),
    }
}
