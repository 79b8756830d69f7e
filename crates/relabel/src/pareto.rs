//! The Pareto frontier PF(κ) = max { R(τ) : C(τ) ≤ κ } and the paper's Algorithm 4.

use rayon::prelude::*;

use crate::error::{check_finite, check_len, Error, Result};
use crate::rng::Rng;

/// PF(κ) queries in O(log n) after one O(n log n) sort.
#[derive(Debug, Clone)]
pub struct Frontier {
    /// Trajectory costs, ascending.
    costs: Vec<f64>,
    /// Best return among the first i+1 sorted trajectories.
    best_return: Vec<f64>,
    /// Its trajectory index (lowest index among equal returns).
    best_index: Vec<usize>,
}

impl Frontier {
    /// Build from per-trajectory returns and cost returns.
    pub fn new(returns: &[f32], costs: &[f32]) -> Result<Self> {
        check_len("cost_returns", returns.len(), costs.len())?;
        if returns.is_empty() {
            return Err(Error::Empty { field: "returns" });
        }
        check_finite("returns", returns)?;
        check_finite("cost_returns", costs)?;
        let mut order: Vec<usize> = (0..returns.len()).collect();
        order.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]).then(a.cmp(&b)));
        let mut sorted_costs = Vec::with_capacity(order.len());
        let mut best_return = Vec::with_capacity(order.len());
        let mut best_index = Vec::with_capacity(order.len());
        let (mut br, mut bi) = (f64::NEG_INFINITY, usize::MAX);
        for &i in &order {
            let r = returns[i] as f64;
            if r > br || (r == br && i < bi) {
                br = r;
                bi = i;
            }
            sorted_costs.push(costs[i] as f64);
            best_return.push(br);
            best_index.push(bi);
        }
        Ok(Frontier {
            costs: sorted_costs,
            best_return,
            best_index,
        })
    }

    /// (PF(κ), argmax trajectory) or None when no trajectory has cost ≤ κ.
    pub fn query(&self, kappa: f64) -> Option<(f64, usize)> {
        let k = self.costs.partition_point(|&c| c <= kappa);
        (k > 0).then(|| (self.best_return[k - 1], self.best_index[k - 1]))
    }

    /// Smallest and largest cost.
    pub fn cost_range(&self) -> (f64, f64) {
        (self.costs[0], self.costs[self.costs.len() - 1])
    }
}

/// One augmented trajectory: a copy of `source` whose whole RTG/CTG sequence is shifted so
/// that it starts at (`target_return`, `target_cost`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Augment {
    pub source: usize,
    pub target_return: f64,
    pub target_cost: f64,
}

/// The most augmented trajectories one call may add: 2^26 (about 1.6 GB of rows). More
/// would not fit this kind of machine, and a request past it is a typo, not a plan.
pub const MAX_SAMPLES: usize = 1 << 26;

/// `n_samples` within [`MAX_SAMPLES`], as an error naming the option otherwise (an
/// allocation that large aborts the process instead of failing).
pub fn check_samples(n_samples: usize) -> Result<()> {
    if n_samples > MAX_SAMPLES {
        return Err(Error::InvalidOption {
            name: "pf_samples",
            reason: format!("{n_samples} is more than the limit of {MAX_SAMPLES}"),
        });
    }
    Ok(())
}

/// One draw of Algorithm 4: κ_i, ρ_i, the frontier's argmax τ* for κ_i, and a third
/// uniform of the same stream (what [`crate::near_pf`] draws its source with).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Draw {
    pub kappa: f64,
    pub rho: f64,
    pub argmax: usize,
    pub u: f64,
}

/// Algorithm 4's draws (lines 3–5): κ_i ~ U(c_min, c_max), ρ_i ~ U(PF(κ_i), r_max), τ*.
/// Sample i uses its own random stream, so the result is independent of thread count.
pub(crate) fn draws(
    frontier: &Frontier,
    returns: &[f32],
    n_samples: usize,
    seed: u64,
) -> Vec<Draw> {
    let (c_min, c_max) = frontier.cost_range();
    let r_max = returns
        .iter()
        .fold(f64::NEG_INFINITY, |a, &r| a.max(r as f64));
    (0..n_samples)
        .into_par_iter()
        .map(|i| {
            let mut rng = Rng::stream(seed, 0xA4, i as u64);
            let kappa = rng.uniform_range(c_min, c_max);
            let (pf, argmax) = frontier
                .query(kappa)
                .expect("kappa >= c_min, so the cheapest trajectory qualifies");
            let rho = rng.uniform_range(pf, r_max);
            Draw {
                kappa,
                rho,
                argmax,
                u: rng.uniform(),
            }
        })
        .collect()
}

/// Algorithm 4 (paper): for i = 1..N draw κ_i ~ U(c_min, c_max), ρ_i ~ U(PF(κ_i), r_max),
/// take τ* = argmax{R : C ≤ κ_i}, and relabel a copy of τ* to start at (ρ_i, κ_i).
pub fn augment_paper(
    returns: &[f32],
    costs: &[f32],
    n_samples: usize,
    seed: u64,
) -> Result<Vec<Augment>> {
    check_samples(n_samples)?;
    let frontier = Frontier::new(returns, costs)?;
    Ok(draws(&frontier, returns, n_samples, seed)
        .into_iter()
        .map(|d| Augment {
            source: d.argmax,
            target_return: d.rho,
            target_cost: d.kappa,
        })
        .collect())
}

/// PF(κ) for each κ (−inf where no trajectory qualifies) and its argmax (−1 there).
pub fn pareto_frontier(
    returns: &[f32],
    costs: &[f32],
    kappas: &[f64],
) -> Result<(Vec<f64>, Vec<i64>)> {
    let frontier = Frontier::new(returns, costs)?;
    if let Some(i) = kappas.iter().position(|k| k.is_nan()) {
        return Err(Error::NonFinite {
            field: "kappas",
            index: i,
        });
    }
    Ok(kappas
        .iter()
        .map(|&k| match frontier.query(k) {
            Some((v, i)) => (v, i as i64),
            None => (f64::NEG_INFINITY, -1),
        })
        .unzip())
}
