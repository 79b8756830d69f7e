//! Everything Algorithm 1 does after the critics, fused: original RTG/CTG, κ selection
//! (line 8) and Algorithm 2, in one backward walk per trajectory. `relabel.rs` holds the
//! single-trajectory reference and the unfused [`crate::relabel::relabel_all`]; a property
//! test checks the two agree bit for bit.

use std::mem::MaybeUninit;

use rayon::prelude::*;

use crate::alloc::{assume_init, uninit_f32};
use crate::episodes::split_mut;
use crate::error::Result;
use crate::relabel::{
    check_inputs, floored, monomorphic, relabel_step, select_kappa, Relabeled, Rule,
};

/// Everything Algorithm 1 needs per step after the critics, laid out as the label rows of
/// T ∪ {τ'}: `rtg_labels` holds the plain RTG of the N steps followed by their relabeled
/// RTG (2N values; same for `ctg_labels`), so the relabeled copy of step i reads row N + i
/// and nothing is concatenated afterwards. `kappa` is the critic chosen per trajectory
/// (Algorithm 1 line 8, from C_0 and Q_c[κ](s_0, a_0)); `changed` counts, per trajectory,
/// the steps the critic branch relabeled.
#[derive(Debug, Clone, PartialEq)]
pub struct Labeled {
    pub rtg_labels: Vec<f32>,
    pub ctg_labels: Vec<f32>,
    pub kappa: Vec<i64>,
    pub changed: Vec<i64>,
}

impl Labeled {
    /// The plain suffix sums of rewards (the first half of `rtg_labels`).
    pub fn rtg(&self) -> &[f32] {
        &self.rtg_labels[..self.rtg_labels.len() / 2]
    }
    /// The plain suffix sums of costs.
    pub fn ctg(&self) -> &[f32] {
        &self.ctg_labels[..self.ctg_labels.len() / 2]
    }
    /// Algorithm 2's output, as [`crate::relabel::relabel_all`] returns it (copied).
    pub fn relabeled(&self) -> Relabeled {
        Relabeled {
            rtg: self.rtg_labels[self.rtg_labels.len() / 2..].to_vec(),
            ctg: self.ctg_labels[self.ctg_labels.len() / 2..].to_vec(),
            changed: self.changed.clone(),
        }
    }
}

/// Original suffix sums, κ selection and relabeling: everything after the critics.
///
/// After a pass for the trajectory cost totals (κ selection needs C_0; with one critic
/// there is nothing to select and the pass is skipped), one backward pass per trajectory
/// produces all four label sequences: the plain sums and Algorithm 2 share their loads and
/// their dependency chains overlap, and the outputs are never zero-filled first. Results
/// are bit-identical to `returns_to_go` plus [`relabel_all`] (a property test).
pub fn label_all(
    rewards: &[f32],
    costs: &[f32],
    q_r: &[f32],
    q_c: &[f32],
    m: usize,
    offsets: &[i64],
    rule: impl Into<Rule>,
) -> Result<Labeled> {
    let run = monomorphic!(rule.into(), label_one);
    check_inputs(rewards, costs, q_r, q_c, m, offsets)?;
    let n = rewards.len();
    let n_traj = offsets.len() - 1;
    let kappa = if m == 1 {
        // One critic: line 8's argmin has nothing to choose, so C_0 is not needed.
        vec![0i64; n_traj]
    } else {
        let c0 = cost_totals(costs, offsets);
        let mut first = vec![0.0f32; m * n_traj];
        for k in 0..m {
            for j in 0..n_traj {
                first[k * n_traj + j] = q_c[k * n + offsets[j] as usize];
            }
        }
        select_kappa(&first, m, &c0)?
    };
    // Two buffers of 2N, [plain | relabeled]: the layout the dataset table indexes, and
    // two fresh allocations instead of four (10-20% faster at 1M-10M steps, A/B).
    let (mut rtg_labels, mut ctg_labels) = (uninit_f32(2 * n), uninit_f32(2 * n));
    let (rtg, new_r) = rtg_labels.split_at_mut(n);
    let (ctg, new_c) = ctg_labels.split_at_mut(n);
    // Outputs are split per block, and per trajectory only inside the block's task, so no
    // per-trajectory table is built up front (at 10M steps that was ~10 MB of fresh memory).
    let bounds: Vec<i64> = (0..n_traj)
        .step_by(TRAJ_BLOCK)
        .chain([n_traj])
        .map(|j| offsets[j])
        .collect();
    let blocks: Vec<Outs<'_>> = split_mut(rtg, &bounds)
        .into_iter()
        .zip(split_mut(ctg, &bounds))
        .zip(
            split_mut(new_r, &bounds)
                .into_iter()
                .zip(split_mut(new_c, &bounds)),
        )
        .map(|((rtg, ctg), (new_r, new_c))| Outs {
            rtg,
            ctg,
            new_r,
            new_c,
        })
        .collect();
    let mut changed = vec![0i64; n_traj];
    blocks
        .into_par_iter()
        .zip(changed.par_chunks_mut(TRAJ_BLOCK))
        .enumerate()
        .for_each(|(b, (mut outs, changed))| {
            // Last trajectory first: each walk runs back to front, so the block is read and
            // written as one descending stream that the prefetchers can follow (walking the
            // block front to back measured 20-50% slower at 10M steps).
            let first = b * TRAJ_BLOCK;
            for (i, o) in changed.iter_mut().enumerate().rev() {
                let j = first + i;
                let (a, e) = (offsets[j] as usize, offsets[j + 1] as usize);
                let row = kappa[j] as usize * n;
                let mut t = Traj {
                    r: &rewards[a..e],
                    c: &costs[a..e],
                    qr: &q_r[row + a..row + e],
                    qc: &q_c[row + a..row + e],
                    out: outs.split_last(e - a),
                };
                *o = run(&mut t);
            }
        });
    // SAFETY: the offsets partition 0..n into non-empty trajectories (check_inputs), and
    // `label_one` writes every step of each one, in both halves (`start` then `step` down
    // to 0).
    let (rtg_labels, ctg_labels) = unsafe { (assume_init(rtg_labels), assume_init(ctg_labels)) };
    Ok(Labeled {
        rtg_labels,
        ctg_labels,
        kappa,
        changed,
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

/// Four label output slices: a block's, or one trajectory's.
struct Outs<'a> {
    rtg: &'a mut [MaybeUninit<f32>],
    ctg: &'a mut [MaybeUninit<f32>],
    new_r: &'a mut [MaybeUninit<f32>],
    new_c: &'a mut [MaybeUninit<f32>],
}

impl<'a> Outs<'a> {
    /// Split off the last `len` steps (the block's last trajectory not yet walked).
    fn split_last(&mut self, len: usize) -> Outs<'a> {
        fn tail<'a>(s: &mut &'a mut [MaybeUninit<f32>], len: usize) -> &'a mut [MaybeUninit<f32>] {
            let keep = s.len() - len;
            let (head, tail) = std::mem::take(s).split_at_mut(keep);
            *s = head;
            tail
        }
        Outs {
            rtg: tail(&mut self.rtg, len),
            ctg: tail(&mut self.ctg, len),
            new_r: tail(&mut self.new_r, len),
            new_c: tail(&mut self.new_c, len),
        }
    }
}

/// One trajectory's inputs (critic row already chosen) and its four label outputs.
struct Traj<'a> {
    r: &'a [f32],
    c: &'a [f32],
    qr: &'a [f32],
    qc: &'a [f32],
    out: Outs<'a>,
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
        self.out.rtg[i].write(w.sum_r);
        self.out.ctg[i].write(w.sum_c);
        self.out.new_r[i].write(w.next_r);
        self.out.new_c[i].write(w.next_c);
    }

    /// Step i = t − 1 < T − 1, exactly as `returns_to_go` and `relabel_loop` compute it.
    #[inline(always)]
    fn step<const MODE: u8, const FLOOR: u8>(&mut self, i: usize, w: &mut Walk) {
        let (ri, ci) = (self.r[i], self.c[i]);
        // w.sum_c is still the plain CTG at s_t (t = i + 1): the `Own` floor.
        let vc = floored::<FLOOR>(self.qc[i + 1], w.sum_c);
        w.sum_r += ri;
        w.sum_c += ci;
        self.out.rtg[i].write(w.sum_r);
        self.out.ctg[i].write(w.sum_c);
        let (new_r, new_c, hit) =
            relabel_step::<MODE>(ri, ci, self.qr[i + 1], vc, w.next_r, w.next_c);
        w.changed += usize::from(hit);
        (w.next_r, w.next_c) = (new_r, new_c);
        self.out.new_r[i].write(w.next_r);
        self.out.new_c[i].write(w.next_c);
    }
}

/// Trajectories per parallel task of the label walk.
const TRAJ_BLOCK: usize = 256;

/// One trajectory back to front; returns the steps the critic branch changed.
fn label_one<const MODE: u8, const FLOOR: u8>(t: &mut Traj<'_>) -> i64 {
    let mut w = Walk::default();
    t.start(&mut w);
    for i in (0..t.r.len() - 1).rev() {
        t.step::<MODE, FLOOR>(i, &mut w);
    }
    w.changed as i64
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
