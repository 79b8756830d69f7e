//! Algorithm 2 (joint backward relabeling), its Ablation-1 variant (separate), the QDT
//! reward-only variant, and Algorithm 1's κ selection.

use rayon::prelude::*;

use std::mem::MaybeUninit;

use crate::alloc::{assume_init, uninit_f32, zeroed_f32};
use crate::episodes::{split_mut, validate_offsets};
use crate::error::{check_finite, check_len, Error, Result};

/// How the critic values may replace the returns of the trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Algorithm 2: replace RTG and CTG together, only when the critics are better on both.
    Joint,
    /// Ablation 1 (Appendix C.1): test and replace reward and cost independently.
    Separate,
    /// QDT: relabel the RTG only; the CTG stays the plain suffix sum.
    RewardOnly,
}

impl Mode {
    /// Parse "joint" / "separate" / "reward_only".
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "joint" => Ok(Mode::Joint),
            "separate" => Ok(Mode::Separate),
            "reward_only" => Ok(Mode::RewardOnly),
            other => Err(Error::InvalidOption {
                name: "mode",
                reason: format!("expected joint, separate or reward_only, got {other:?}"),
            }),
        }
    }
}

/// Relabel one trajectory of length T (0-based). `qr[t]`, `qc[t]` are the chosen critics'
/// Q(s_t, a_t) in RTG units. Starting from R'[T] = C'[T] = 0, for t = T … 1:
/// R'[t-1] = r[t-1] + R'[t], C'[t-1] = c[t-1] + C'[t]; then, for t < T, the critic branch
/// (Mode) may replace them with r[t-1] + qr[t], c[t-1] + qc[t].
/// Returns the number of steps whose label the critic branch changed.
pub fn relabel_trajectory(
    r: &[f32],
    c: &[f32],
    qr: &[f32],
    qc: &[f32],
    mode: Mode,
    out_r: &mut [f32],
    out_c: &mut [f32],
) -> usize {
    // One monomorphic loop per mode, so the mode test is not in the loop.
    match mode {
        Mode::Joint => relabel_loop::<0>(r, c, qr, qc, out_r, out_c),
        Mode::Separate => relabel_loop::<1>(r, c, qr, qc, out_r, out_c),
        Mode::RewardOnly => relabel_loop::<2>(r, c, qr, qc, out_r, out_c),
    }
}

/// `cond ? a : b` through bit masks. The conditions depend on critic noise, so a branch
/// would mispredict about half the time; this keeps the loop on its dependency chain
/// (measured 5x faster than the branchy form on noisy critics).
#[inline(always)]
fn select(cond: bool, a: f32, b: f32) -> f32 {
    let m = u32::from(cond).wrapping_neg();
    f32::from_bits((a.to_bits() & m) | (b.to_bits() & !m))
}

#[inline(always)]
fn relabel_loop<const MODE: u8>(
    r: &[f32],
    c: &[f32],
    qr: &[f32],
    qc: &[f32],
    out_r: &mut [f32],
    out_c: &mut [f32],
) -> usize {
    let t_len = r.len();
    if t_len == 0 {
        return 0;
    }
    let (r, c, qr, qc) = (&r[..t_len], &c[..t_len], &qr[..t_len], &qc[..t_len]);
    let (out_r, out_c) = (&mut out_r[..t_len], &mut out_c[..t_len]);
    // t = T: no critic value after the last step.
    let (mut next_r, mut next_c) = (r[t_len - 1], c[t_len - 1]);
    out_r[t_len - 1] = next_r;
    out_c[t_len - 1] = next_c;
    let mut changed = 0usize;
    for i in (0..t_len - 1).rev() {
        // i = t − 1; the critic values are those at s_t, t = i + 1.
        let (vr, vc) = (qr[i + 1], qc[i + 1]);
        let better_r = vr >= next_r;
        let better_c = vc <= next_c;
        let (use_r, use_c) = match MODE {
            0 => (better_r & better_c, better_r & better_c),
            1 => (better_r, better_c),
            _ => (better_r, false),
        };
        let new_r = r[i] + select(use_r, vr, next_r);
        let new_c = c[i] + select(use_c, vc, next_c);
        changed += usize::from((use_r & (vr > next_r)) | (use_c & (vc < next_c)));
        out_r[i] = new_r;
        out_c[i] = new_c;
        next_r = new_r;
        next_c = new_c;
    }
    changed
}

/// Output of [`relabel_all`].
#[derive(Debug, Clone, PartialEq)]
pub struct Relabeled {
    /// Relabeled RTG per step.
    pub rtg: Vec<f32>,
    /// Relabeled CTG per step.
    pub ctg: Vec<f32>,
    /// Steps changed by the critic branch, per trajectory.
    pub changed: Vec<i64>,
}

/// Relabel every trajectory with the critic row `kappa[j]` of the `[m, N]` row-major
/// critic matrices `q_r`, `q_c`.
#[allow(clippy::too_many_arguments)]
pub fn relabel_all(
    rewards: &[f32],
    costs: &[f32],
    q_r: &[f32],
    q_c: &[f32],
    m: usize,
    offsets: &[i64],
    kappa: &[i64],
    mode: Mode,
) -> Result<Relabeled> {
    check_inputs(rewards, costs, q_r, q_c, m, offsets)?;
    let n_traj = offsets.len() - 1;
    check_len("kappa index (one per trajectory)", n_traj, kappa.len())?;
    if let Some(j) = kappa.iter().position(|&k| k < 0 || k as usize >= m) {
        return Err(Error::InvalidOption {
            name: "kappa index",
            reason: format!("trajectory {j}: index {} outside 0..{m}", kappa[j]),
        });
    }
    Ok(relabel_checked(
        rewards, costs, q_r, q_c, offsets, kappa, mode,
    ))
}

/// Shapes, offsets and finiteness of everything the relabel passes read, checked once.
fn check_inputs(
    rewards: &[f32],
    costs: &[f32],
    q_r: &[f32],
    q_c: &[f32],
    m: usize,
    offsets: &[i64],
) -> Result<()> {
    let n = rewards.len();
    check_len("costs", n, costs.len())?;
    validate_offsets(offsets, n)?;
    if m == 0 {
        return Err(Error::InvalidOption {
            name: "q_r",
            reason: "needs at least one critic row (m >= 1)".into(),
        });
    }
    check_len("q_r (m * N)", m * n, q_r.len())?;
    check_len("q_c (m * N)", m * n, q_c.len())?;
    for (name, values) in [
        ("rewards", rewards),
        ("costs", costs),
        ("q_c", q_c),
        ("q_r", q_r),
    ] {
        check_finite(name, values)?;
    }
    Ok(())
}

/// Algorithm 2 over every trajectory; inputs already passed [`check_inputs`] and `kappa`
/// indexes valid rows.
fn relabel_checked(
    rewards: &[f32],
    costs: &[f32],
    q_r: &[f32],
    q_c: &[f32],
    offsets: &[i64],
    kappa: &[i64],
    mode: Mode,
) -> Relabeled {
    let n = rewards.len();
    let mut rtg = zeroed_f32(n);
    let mut ctg = zeroed_f32(n);
    let changed: Vec<i64> = split_mut(&mut rtg, offsets)
        .into_par_iter()
        .zip(split_mut(&mut ctg, offsets))
        .enumerate()
        .map(|(j, (o_r, o_c))| {
            let (a, b) = (offsets[j] as usize, offsets[j + 1] as usize);
            let row = kappa[j] as usize * n;
            relabel_trajectory(
                &rewards[a..b],
                &costs[a..b],
                &q_r[row + a..row + b],
                &q_c[row + a..row + b],
                mode,
                o_r,
                o_c,
            ) as i64
        })
        .collect();
    Relabeled { rtg, ctg, changed }
}

/// Everything Algorithm 1 needs per step after the critics: original labels, the κ chosen
/// per trajectory (line 8, from C_0 and Q_c[κ](s_0, a_0)), and the relabeled labels.
#[derive(Debug, Clone, PartialEq)]
pub struct Labeled {
    pub rtg: Vec<f32>,
    pub ctg: Vec<f32>,
    pub kappa: Vec<i64>,
    pub relabeled: Relabeled,
}

/// Original suffix sums, κ selection and relabeling: everything after the critics.
///
/// After a pass for the trajectory cost totals (κ selection needs C_0), one backward pass
/// per trajectory produces all four labels: the plain sums and Algorithm 2 share their
/// loads and their dependency chains overlap, and the outputs are never zero-filled first.
/// Results are bit-identical to `returns_to_go` plus [`relabel_all`] (a property test).
pub fn label_all(
    rewards: &[f32],
    costs: &[f32],
    q_r: &[f32],
    q_c: &[f32],
    m: usize,
    offsets: &[i64],
    mode: Mode,
) -> Result<Labeled> {
    check_inputs(rewards, costs, q_r, q_c, m, offsets)?;
    let n = rewards.len();
    let n_traj = offsets.len() - 1;
    let c0 = cost_totals(costs, offsets);
    let mut first = vec![0.0f32; m * n_traj];
    for k in 0..m {
        for j in 0..n_traj {
            first[k * n_traj + j] = q_c[k * n + offsets[j] as usize];
        }
    }
    let kappa = select_kappa(&first, m, &c0)?;
    let mut out = [uninit_f32(n), uninit_f32(n), uninit_f32(n), uninit_f32(n)];
    let [rtg, ctg, new_r, new_c] = &mut out;
    let mut trajs: Vec<Traj<'_>> = split_mut(rtg, offsets)
        .into_iter()
        .zip(split_mut(ctg, offsets))
        .zip(
            split_mut(new_r, offsets)
                .into_iter()
                .zip(split_mut(new_c, offsets)),
        )
        .enumerate()
        .map(|(j, ((rtg, ctg), (new_r, new_c)))| {
            let (a, b) = (offsets[j] as usize, offsets[j + 1] as usize);
            let row = kappa[j] as usize * n;
            Traj {
                r: &rewards[a..b],
                c: &costs[a..b],
                qr: &q_r[row + a..row + b],
                qc: &q_c[row + a..row + b],
                rtg,
                ctg,
                new_r,
                new_c,
            }
        })
        .collect();
    let changed: Vec<i64> = trajs
        .par_iter_mut()
        .map(|t| match mode {
            Mode::Joint => label_one::<0>(t),
            Mode::Separate => label_one::<1>(t),
            Mode::RewardOnly => label_one::<2>(t),
        })
        .collect();
    drop(trajs);
    // SAFETY: the offsets partition 0..n into non-empty trajectories (check_inputs), and
    // `label_lanes` writes every step of each one (`start` then `step` down to 0).
    let [rtg, ctg, new_r, new_c] = out.map(|v| unsafe { assume_init(v) });
    Ok(Labeled {
        rtg,
        ctg,
        kappa,
        relabeled: Relabeled {
            rtg: new_r,
            ctg: new_c,
            changed,
        },
    })
}

/// C_0 of every trajectory, summed back to front in f32 exactly as the label pass sums it
/// (so κ selection sees the CTG the labels start from). A sum is one dependency chain, so
/// four trajectories are summed side by side over their common length, then finished.
fn cost_totals(costs: &[f32], offsets: &[i64]) -> Vec<f32> {
    const W: usize = 4;
    let mut c0 = vec![0.0f32; offsets.len() - 1];
    c0.par_chunks_mut(W).enumerate().for_each(|(g, out)| {
        let first = g * W;
        let spans: Vec<&[f32]> = (first..first + out.len())
            .map(|j| &costs[offsets[j] as usize..offsets[j + 1] as usize])
            .collect();
        if let [a, b, c, d] = spans[..] {
            let common = a.len().min(b.len()).min(c.len()).min(d.len());
            let mut acc = [0.0f32; W];
            for k in 1..=common {
                acc[0] += a[a.len() - k];
                acc[1] += b[b.len() - k];
                acc[2] += c[c.len() - k];
                acc[3] += d[d.len() - k];
            }
            for ((o, span), mut v) in out.iter_mut().zip(&spans).zip(acc) {
                for &x in span[..span.len() - common].iter().rev() {
                    v += x;
                }
                *o = v;
            }
        } else {
            for (o, span) in out.iter_mut().zip(&spans) {
                *o = span.iter().rev().fold(0.0f32, |acc, &v| acc + v);
            }
        }
    });
    c0
}

/// One trajectory's inputs (critic row already chosen) and its four label outputs.
struct Traj<'a> {
    r: &'a [f32],
    c: &'a [f32],
    qr: &'a [f32],
    qc: &'a [f32],
    rtg: &'a mut [MaybeUninit<f32>],
    ctg: &'a mut [MaybeUninit<f32>],
    new_r: &'a mut [MaybeUninit<f32>],
    new_c: &'a mut [MaybeUninit<f32>],
}

/// The running values of one backward walk: plain sums and relabeled labels at t.
#[derive(Clone, Copy, Default)]
struct Walk {
    sum_r: f32,
    sum_c: f32,
    next_r: f32,
    next_c: f32,
    changed: usize,
}

impl Traj<'_> {
    /// t = T: the last step has no critic value after it.
    #[inline(always)]
    fn start(&mut self, w: &mut Walk) {
        let i = self.r.len() - 1;
        *w = Walk {
            sum_r: self.r[i],
            sum_c: self.c[i],
            next_r: self.r[i],
            next_c: self.c[i],
            changed: 0,
        };
        self.rtg[i].write(w.sum_r);
        self.ctg[i].write(w.sum_c);
        self.new_r[i].write(w.next_r);
        self.new_c[i].write(w.next_c);
    }

    /// Step i = t − 1 < T − 1, exactly as `returns_to_go` and `relabel_loop` compute it.
    #[inline(always)]
    fn step<const MODE: u8>(&mut self, i: usize, w: &mut Walk) {
        let (ri, ci) = (self.r[i], self.c[i]);
        w.sum_r += ri;
        w.sum_c += ci;
        self.rtg[i].write(w.sum_r);
        self.ctg[i].write(w.sum_c);
        let (vr, vc) = (self.qr[i + 1], self.qc[i + 1]);
        let better_r = vr >= w.next_r;
        let better_c = vc <= w.next_c;
        let (use_r, use_c) = match MODE {
            0 => (better_r & better_c, better_r & better_c),
            1 => (better_r, better_c),
            _ => (better_r, false),
        };
        w.changed += usize::from((use_r & (vr > w.next_r)) | (use_c & (vc < w.next_c)));
        w.next_r = ri + select(use_r, vr, w.next_r);
        w.next_c = ci + select(use_c, vc, w.next_c);
        self.new_r[i].write(w.next_r);
        self.new_c[i].write(w.next_c);
    }
}

/// One trajectory back to front; returns the steps the critic branch changed.
fn label_one<const MODE: u8>(t: &mut Traj<'_>) -> i64 {
    let mut w = Walk::default();
    t.start(&mut w);
    for i in (0..t.r.len() - 1).rev() {
        t.step::<MODE>(i, &mut w);
    }
    w.changed as i64
}

/// Algorithm 1 line 8: per trajectory j, the critic row k minimising
/// |q_c_first[k, j] − cost_returns[j]|; ties go to the lowest k.
pub fn select_kappa(q_c_first: &[f32], m: usize, cost_returns: &[f32]) -> Result<Vec<i64>> {
    let n_traj = cost_returns.len();
    if m == 0 || n_traj == 0 {
        return Err(Error::Empty {
            field: "q_c_first / cost_returns",
        });
    }
    check_len("q_c_first (m * n_traj)", m * n_traj, q_c_first.len())?;
    check_finite("q_c_first", q_c_first)?;
    check_finite("cost_returns", cost_returns)?;
    Ok((0..n_traj)
        .into_par_iter()
        .map(|j| {
            let mut best = 0usize;
            let mut best_d = f32::INFINITY;
            for k in 0..m {
                let d = (q_c_first[k * n_traj + j] - cost_returns[j]).abs();
                if d < best_d {
                    best_d = d;
                    best = k;
                }
            }
            best as i64
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episodes::returns_to_go;

    #[test]
    fn cost_totals_equal_the_suffix_sums_bit_for_bit() {
        // Uneven lengths, 1..=13, over groups of four and a remainder group.
        let lens: Vec<usize> = (0..23).map(|j| 1 + (j * 7) % 13).collect();
        let mut offsets = vec![0i64];
        for l in &lens {
            offsets.push(offsets.last().unwrap() + *l as i64);
        }
        let n = *offsets.last().unwrap() as usize;
        let costs: Vec<f32> = (0..n)
            .map(|i| ((i * 37) % 11) as f32 * 0.1 + 1e-3)
            .collect();
        let ctg = returns_to_go(&costs, &offsets).unwrap();
        let want: Vec<f32> = offsets[..lens.len()]
            .iter()
            .map(|&o| ctg[o as usize])
            .collect();
        assert_eq!(cost_totals(&costs, &offsets), want);
    }
}
