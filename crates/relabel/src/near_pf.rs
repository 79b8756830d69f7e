//! Algorithm 4 with a spread source (a deviation, `pf_method="near"`): τ* is drawn uniformly
//! among the trajectories within δ of the frontier, {τ : C(τ) ≤ κ_i, R(τ) ≥ PF(κ_i) − δ},
//! instead of being the frontier's argmax.
//!
//! Why: on a flat stretch of the frontier the argmax is one trajectory for a whole range of
//! κ_i, so the listing gives it a large share of the copies (measured on the generated
//! CarCircle file: 11 distinct sources for 300 draws, one with 22% of them). With δ = 0 the
//! set is the argmax and its ties, so the listing is the δ = 0 case.

use crate::error::{check_len, Error, Result};
use crate::pareto::{check_samples, draws, Augment, Frontier};

/// A Fenwick tree of counts: insert one, count a prefix, find the k-th inserted.
struct Counts {
    tree: Vec<u32>,
}

impl Counts {
    fn new(n: usize) -> Self {
        Counts {
            tree: vec![0; n + 1],
        }
    }

    fn insert(&mut self, pos: usize) {
        let mut i = pos + 1;
        while i < self.tree.len() {
            self.tree[i] += 1;
            i += i & i.wrapping_neg();
        }
    }

    /// Inserted positions in [0, len).
    fn prefix(&self, len: usize) -> u32 {
        let (mut i, mut s) = (len, 0);
        while i > 0 {
            s += self.tree[i];
            i &= i - 1;
        }
        s
    }

    /// The position of the (k+1)-th inserted entry (k < the total count).
    fn select(&self, mut k: u32) -> usize {
        let n = self.tree.len() - 1;
        let (mut pos, mut step) = (0, n.next_power_of_two());
        while step > 0 {
            let next = pos + step;
            if next <= n && self.tree[next] <= k {
                k -= self.tree[next];
                pos = next;
            }
            step >>= 1;
        }
        pos
    }
}

/// For each (κ_j, u_j): the source drawn from {i : C_i ≤ κ_j, R_i ≥ PF(κ_j) − δ}, ordered by
/// return (descending, ties by index), at position ⌊u_j · count⌋. `u_j` in [0, 1). A κ_j
/// below every cost gets `None`. One O((n + m) log n) sweep over κ in ascending order.
pub fn near_frontier_pick(
    returns: &[f32],
    costs: &[f32],
    kappas: &[f64],
    u: &[f64],
    delta: f64,
) -> Result<Vec<Option<usize>>> {
    check_len("u", kappas.len(), u.len())?;
    check_delta(delta)?;
    if let Some(index) = kappas.iter().position(|k| k.is_nan()) {
        return Err(Error::NonFinite {
            field: "kappas",
            index,
        });
    }
    if let Some(i) = u.iter().position(|v| !(0.0..1.0).contains(v)) {
        return Err(Error::InvalidOption {
            name: "u",
            reason: format!("entry {i} is {}, not in [0, 1)", u[i]),
        });
    }
    let frontier = Frontier::new(returns, costs)?;
    Ok(pick(&frontier, returns, costs, kappas, u, delta))
}

fn check_delta(delta: f64) -> Result<()> {
    if !(delta.is_finite() && delta >= 0.0) {
        return Err(Error::InvalidOption {
            name: "pf_options",
            reason: format!("delta must be finite and >= 0, got {delta}"),
        });
    }
    Ok(())
}

/// [`near_frontier_pick`] on checked inputs and the frontier already built from them.
fn pick(
    frontier: &Frontier,
    returns: &[f32],
    costs: &[f32],
    kappas: &[f64],
    u: &[f64],
    delta: f64,
) -> Vec<Option<usize>> {
    let n = returns.len();
    let mut by_return: Vec<usize> = (0..n).collect();
    by_return.sort_by(|&a, &b| returns[b].total_cmp(&returns[a]).then(a.cmp(&b)));
    let sorted_returns: Vec<f64> = by_return.iter().map(|&i| returns[i] as f64).collect();
    let mut rank = vec![0; n];
    for (r, &i) in by_return.iter().enumerate() {
        rank[i] = r;
    }
    let mut by_cost: Vec<usize> = (0..n).collect();
    by_cost.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]).then(a.cmp(&b)));
    let mut queries: Vec<usize> = (0..kappas.len()).collect();
    queries.sort_by(|&a, &b| kappas[a].total_cmp(&kappas[b]).then(a.cmp(&b)));
    let (mut counts, mut inserted) = (Counts::new(n), 0);
    let mut out = vec![None; kappas.len()];
    for &q in &queries {
        let kappa = kappas[q];
        while inserted < n && costs[by_cost[inserted]] as f64 <= kappa {
            counts.insert(rank[by_cost[inserted]]);
            inserted += 1;
        }
        let Some((pf, _)) = frontier.query(kappa) else {
            continue;
        };
        let band = sorted_returns.partition_point(|&r| r >= pf - delta);
        let count = counts.prefix(band);
        // The argmax has R = PF ≥ PF − δ and C ≤ κ, so count ≥ 1.
        let k = ((u[q] * count as f64) as u32).min(count - 1);
        out[q] = Some(by_return[counts.select(k)]);
    }
    out
}

/// Algorithm 4 with the spread source: κ_i and ρ_i drawn as the listing draws them (the
/// same streams, so the same seed gives the same targets as
/// [`crate::pareto::augment_paper`]), then τ* from the δ-band by a third uniform.
pub fn augment_near(
    returns: &[f32],
    costs: &[f32],
    n_samples: usize,
    delta: f64,
    seed: u64,
) -> Result<Vec<Augment>> {
    check_samples(n_samples)?;
    check_delta(delta)?;
    let frontier = Frontier::new(returns, costs)?;
    let draws = draws(&frontier, returns, n_samples, seed);
    let kappas: Vec<f64> = draws.iter().map(|d| d.kappa).collect();
    let u: Vec<f64> = draws.iter().map(|d| d.u).collect();
    // The draws are finite κ in [c_min, c_max) and u in [0, 1): no check to repeat.
    let sources = pick(&frontier, returns, costs, &kappas, &u, delta);
    Ok(draws
        .iter()
        .zip(sources)
        .map(|(d, s)| Augment {
            source: s.expect("kappa >= c_min"),
            target_return: d.rho,
            target_cost: d.kappa,
        })
        .collect())
}
