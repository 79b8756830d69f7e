//! OSRL's CDT augmentation (reference osrl.md §2.3), so plain CDT can be trained exactly
//! as OSRL does: grid filter → Pareto set → polynomial frontier → targets above it →
//! nearest-point association with distance-weighted resampling → constant shift.
//! Python's and NumPy's global RNGs are replaced by seeded per-site streams.

use std::collections::HashMap;

use crate::error::{check_finite, check_len, Error, Result};
use crate::pareto::{Augment, MAX_SAMPLES};
use crate::rng::Rng;

/// OSRL's augmentation settings (defaults: deg 4, max_rew_decrease 100, beta 1,
/// augment_percent 0.2, max_reward 600, min_reward 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OsrlOptions {
    pub deg: usize,
    pub max_rew_decrease: f64,
    pub beta: f64,
    pub augment_percent: f64,
    pub max_reward: f64,
    pub min_reward: f64,
}

/// What the augmentation did, for the stats report.
#[derive(Debug, Clone, PartialEq)]
pub struct OsrlResult {
    pub augments: Vec<Augment>,
    pub n_filtered: usize,
    pub n_pareto: usize,
    /// Frontier polynomial, highest power first (NumPy `poly1d` order).
    pub coefficients: Vec<f64>,
}

/// OSRL `grid_filter`: 10 cost × 50 reward bins over the data range, bins in first-appearance
/// order, > 10 members → 10 drawn at random, ≤ 2 members → dropped.
pub fn grid_filter(returns: &[f64], costs: &[f64], seed: u64) -> Result<Vec<usize>> {
    let (cmin, cmax) = min_max(costs);
    let (rmin, rmax) = min_max(returns);
    let (dc, dr) = ((cmax - cmin) / 10.0, (rmax - rmin) / 50.0);
    if dc <= 0.0 || dr <= 0.0 {
        return Err(Error::InvalidOption {
            name: "pf_method=\"osrl\"",
            reason: "every trajectory has the same cost return (or the same return): the grid \
                     filter has zero-width bins; use pf_method=\"paper\" or \"none\""
                .into(),
        });
    }
    let mut index: HashMap<(i64, i64), usize> = HashMap::new();
    let mut bins: Vec<Vec<usize>> = Vec::new();
    for i in 0..returns.len() {
        let key = (
            ((costs[i] - cmin) / dc).floor() as i64,
            ((returns[i] - rmin) / dr).floor() as i64,
        );
        let b = *index.entry(key).or_insert_with(|| {
            bins.push(Vec::new());
            bins.len() - 1
        });
        bins[b].push(i);
    }
    let mut kept = Vec::new();
    for (b, members) in bins.iter().enumerate() {
        if members.len() > 10 {
            let mut pool = members.clone();
            let mut rng = Rng::stream(seed, 0x6F1, b as u64);
            for k in 0..10 {
                let j = k + rng.below((pool.len() - k) as u64) as usize;
                pool.swap(k, j);
            }
            kept.extend_from_slice(&pool[..10]);
        } else if members.len() > 2 {
            kept.extend_from_slice(members);
        }
    }
    Ok(kept)
}

/// Indices i with no j such that C_j ≤ C_i and R_j ≥ R_i with one strict (duplicates kept).
pub fn pareto_set(returns: &[f64], costs: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..returns.len()).collect();
    order.sort_by(|&a, &b| {
        costs[a]
            .total_cmp(&costs[b])
            .then(returns[b].total_cmp(&returns[a]))
    });
    let mut kept = Vec::new();
    let mut best_prev = f64::NEG_INFINITY;
    let mut g = 0;
    while g < order.len() {
        let c = costs[order[g]];
        let group_max = returns[order[g]];
        let mut end = g;
        while end < order.len() && costs[order[end]] == c {
            if returns[order[end]] == group_max && group_max > best_prev {
                kept.push(order[end]);
            }
            end += 1;
        }
        best_prev = best_prev.max(group_max);
        g = end;
    }
    kept.sort_unstable();
    kept
}

/// Least-squares polynomial fit (like `numpy.polyfit`), highest power first. The degree is
/// lowered to `len − 1` when there are too few points.
pub fn polyfit(x: &[f64], y: &[f64], deg: usize) -> Vec<f64> {
    let n = x.len();
    let deg = deg.min(n.saturating_sub(1));
    let cols = deg + 1;
    // Vandermonde with unit-norm columns (NumPy scales the same way), then Householder QR.
    let mut a: Vec<Vec<f64>> = (0..cols)
        .map(|p| x.iter().map(|&xi| xi.powi((deg - p) as i32)).collect())
        .collect();
    let scale: Vec<f64> = a
        .iter()
        .map(|col| {
            col.iter()
                .map(|v| v * v)
                .sum::<f64>()
                .sqrt()
                .max(f64::MIN_POSITIVE)
        })
        .collect();
    for (col, s) in a.iter_mut().zip(&scale) {
        col.iter_mut().for_each(|v| *v /= s);
    }
    let mut b = y.to_vec();
    for k in 0..cols {
        let norm = a[k][k..].iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm == 0.0 {
            continue;
        }
        let alpha = if a[k][k] > 0.0 { -norm } else { norm };
        let mut v: Vec<f64> = a[k][k..].to_vec();
        v[0] -= alpha;
        let vnorm2: f64 = v.iter().map(|t| t * t).sum();
        if vnorm2 == 0.0 {
            continue;
        }
        for col in a.iter_mut().skip(k) {
            let dot: f64 = col[k..].iter().zip(&v).map(|(p, q)| p * q).sum();
            let f = 2.0 * dot / vnorm2;
            col[k..].iter_mut().zip(&v).for_each(|(p, q)| *p -= f * q);
        }
        let dot: f64 = b[k..].iter().zip(&v).map(|(p, q)| p * q).sum();
        let f = 2.0 * dot / vnorm2;
        b[k..].iter_mut().zip(&v).for_each(|(p, q)| *p -= f * q);
    }
    let mut coef = vec![0.0; cols];
    for k in (0..cols).rev() {
        let s: f64 = ((k + 1)..cols).map(|j| a[j][k] * coef[j]).sum();
        coef[k] = if a[k][k].abs() > 1e-300 {
            (b[k] - s) / a[k][k]
        } else {
            0.0
        };
    }
    coef.iter().zip(&scale).map(|(c, s)| c / s).collect()
}

/// Evaluate a polynomial given highest power first (Horner).
pub fn polyval(coef: &[f64], x: f64) -> f64 {
    coef.iter().fold(0.0, |acc, &c| acc * x + c)
}

fn min_max(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        })
}

/// OSRL's `augmentation` over per-trajectory (return, cost) pairs; sources index the input.
pub fn augment_osrl(
    returns: &[f32],
    costs: &[f32],
    opts: OsrlOptions,
    seed: u64,
) -> Result<OsrlResult> {
    check_len("cost_returns", returns.len(), costs.len())?;
    if returns.is_empty() {
        return Err(Error::Empty { field: "returns" });
    }
    check_finite("returns", returns)?;
    check_finite("cost_returns", costs)?;
    let valid = opts.augment_percent.is_finite()
        && opts.augment_percent >= 0.0
        && opts.beta.is_finite()
        && opts.beta > 0.0;
    if !valid {
        return Err(Error::InvalidOption {
            name: "pf_options",
            reason: "augment_percent must be finite and >= 0, beta finite and > 0".into(),
        });
    }
    let r: Vec<f64> = returns.iter().map(|&v| v as f64).collect();
    let c: Vec<f64> = costs.iter().map(|&v| v as f64).collect();
    let filt = grid_filter(&r, &c, seed)?;
    let (fr, fc): (Vec<f64>, Vec<f64>) = filt.iter().map(|&i| (r[i], c[i])).unzip();
    let n_f = filt.len();
    let wanted = (opts.augment_percent * n_f as f64).floor();
    if wanted > MAX_SAMPLES as f64 {
        // A share that asks for more augments than the paper path allows would
        // otherwise abort the process on allocation.
        return Err(Error::InvalidOption {
            name: "pf_options",
            reason: format!(
                "augment_percent {} x {n_f} surviving trajectories asks for more than {MAX_SAMPLES} augments",
                opts.augment_percent
            ),
        });
    }
    let s = wanted as usize;
    if n_f == 0 || s == 0 {
        return Ok(OsrlResult {
            augments: Vec::new(),
            n_filtered: n_f,
            n_pareto: 0,
            coefficients: Vec::new(),
        });
    }
    let par = pareto_set(&fr, &fc);
    let px: Vec<f64> = par.iter().map(|&i| fc[i]).collect();
    let py: Vec<f64> = par.iter().map(|&i| fr[i]).collect();
    let coef = polyfit(&px, &py, opts.deg);
    let (cmin, cmax) = min_max(&fc);
    let mut rng = Rng::stream(seed, 0x7A6, 0);
    let targets: Vec<(f64, f64)> = (0..s)
        .map(|j| {
            let cj = if s == 1 {
                cmin
            } else {
                cmin + (cmax - cmin) * j as f64 / (s - 1) as f64
            };
            let lo = polyval(&coef, cj) + opts.min_reward;
            (cj, rng.uniform_range(lo, opts.max_reward))
        })
        .collect();
    // Stage 1: nearest filtered point with C_i <= c_j (first index wins ties).
    let nearest: Vec<usize> = targets
        .iter()
        .map(|&(cj, rj)| {
            let mut best = (f64::INFINITY, usize::MAX);
            for i in 0..n_f {
                if fc[i] <= cj {
                    let d = ((fc[i] - cj).powi(2) + (fr[i] - rj).powi(2)).sqrt();
                    if d < best.0 {
                        best = (d, i);
                    }
                }
            }
            best.1
        })
        .collect();
    // Stage 2: group by first appearance, resample k-1 neighbours by 1/(d + beta).
    let mut order: Vec<usize> = Vec::new();
    let mut counts: HashMap<usize, usize> = HashMap::new();
    for &m in &nearest {
        let e = counts.entry(m).or_insert(0);
        if *e == 0 {
            order.push(m);
        }
        *e += 1;
    }
    let mut paired: Vec<usize> = Vec::with_capacity(s);
    for (g, &m) in order.iter().enumerate() {
        paired.push(m);
        let k = counts[&m];
        if k > 1 {
            let members: Vec<usize> = (0..n_f)
                .filter(|&i| fc[i] <= fc[m] && fr[i] >= fr[m] - opts.max_rew_decrease)
                .collect();
            let mut cdf = Vec::with_capacity(members.len());
            let mut total = 0.0;
            for &i in &members {
                let d = ((fc[i] - fc[m]).powi(2) + (fr[i] - fr[m]).powi(2)).sqrt();
                total += 1.0 / (d + opts.beta);
                cdf.push(total);
            }
            let mut grng = Rng::stream(seed, 0x57A, g as u64);
            for _ in 1..k {
                let u = grng.uniform() * total;
                let pos = cdf.partition_point(|&x| x <= u).min(members.len() - 1);
                paired.push(members[pos]);
            }
        }
    }
    let augments = paired
        .iter()
        .zip(&targets)
        .map(|(&i, &(cj, rj))| Augment {
            source: filt[i],
            target_return: rj,
            target_cost: cj,
        })
        .collect();
    Ok(OsrlResult {
        augments,
        n_filtered: n_f,
        n_pareto: par.len(),
        coefficients: coef,
    })
}
