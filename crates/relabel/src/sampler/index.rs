//! The owned form of a sampler's trajectory table ([`Index`]): copied and validated once,
//! then each batch checks only the step arrays' lengths before the shared gather.

use super::{build_cdf, gather, validate, Batch, Steps, Table, WindowMode};
use crate::error::{check_len, Result};
use crate::windows::check_k;

/// The per-step arrays a sampler reads (the base dataset and the label sets), without the
/// offsets, which its [`Index`] owns.
#[derive(Debug, Clone, Copy)]
pub struct StepData<'a> {
    pub obs: &'a [f32],
    pub act: &'a [f32],
    pub rewards: &'a [f32],
    pub costs: &'a [f32],
    pub rtg_labels: &'a [f32],
    pub ctg_labels: &'a [f32],
}

/// A sampler's trajectory table and sampling weights, copied and checked once against the
/// step arrays: afterwards each batch re-checks only the arrays' lengths (O(1)), and no
/// later write into the caller's index arrays can change what it draws.
#[derive(Debug, Clone)]
pub struct Index {
    offsets: Vec<i64>,
    source: Vec<i64>,
    label_start: Vec<i64>,
    delta_rtg: Vec<f32>,
    delta_ctg: Vec<f32>,
    cdf: Option<Vec<f64>>,
    obs_dim: usize,
    act_dim: usize,
    n_steps: usize,
    n_labels: usize,
}

impl Index {
    /// Validate `table` against `steps` and own a copy of the index arrays; `weights` (one
    /// per table row, >= 0, not all 0) draw rows by weight instead of uniformly.
    pub fn new(steps: &Steps<'_>, table: &Table<'_>, weights: Option<&[f64]>) -> Result<Self> {
        validate(steps, table)?;
        let cdf = match weights {
            Some(w) => {
                check_len("weights", table.source.len(), w.len())?;
                Some(build_cdf(w)?)
            }
            None => None,
        };
        Ok(Index {
            offsets: steps.offsets.to_vec(),
            source: table.source.to_vec(),
            label_start: table.label_start.to_vec(),
            delta_rtg: table.delta_rtg.to_vec(),
            delta_ctg: table.delta_ctg.to_vec(),
            cdf,
            obs_dim: steps.obs_dim,
            act_dim: steps.act_dim,
            n_steps: steps.rewards.len(),
            n_labels: steps.rtg_labels.len(),
        })
    }

    /// Rows of the trajectory table (output trajectories).
    pub fn n_traj(&self) -> usize {
        self.source.len()
    }

    /// (observation dim, action dim) of the step arrays it was checked against.
    pub fn dims(&self) -> (usize, usize) {
        (self.obs_dim, self.act_dim)
    }

    /// Fill batch `batch` of (`seed`, `k`, `mode`) from `data`, whose arrays must have the
    /// lengths the index was checked against (they are re-checked, not re-validated).
    pub fn sample(
        &self,
        data: &StepData<'_>,
        k: usize,
        mode: WindowMode,
        seed: u64,
        batch: u64,
        out: Batch<'_>,
    ) -> Result<()> {
        check_k(k)?;
        let (n, m) = (self.n_steps, self.n_labels);
        check_len(
            "observations (N * obs_dim)",
            n * self.obs_dim,
            data.obs.len(),
        )?;
        check_len("actions (N * act_dim)", n * self.act_dim, data.act.len())?;
        check_len("rewards", n, data.rewards.len())?;
        check_len("costs", n, data.costs.len())?;
        check_len("rtg_labels", m, data.rtg_labels.len())?;
        check_len("ctg_labels", m, data.ctg_labels.len())?;
        let steps = Steps {
            obs: data.obs,
            obs_dim: self.obs_dim,
            act: data.act,
            act_dim: self.act_dim,
            rewards: data.rewards,
            costs: data.costs,
            offsets: &self.offsets,
            rtg_labels: data.rtg_labels,
            ctg_labels: data.ctg_labels,
        };
        let table = Table {
            source: &self.source,
            label_start: &self.label_start,
            delta_rtg: &self.delta_rtg,
            delta_ctg: &self.delta_ctg,
        };
        gather(
            &steps,
            &table,
            self.cdf.as_deref(),
            k,
            mode,
            seed,
            batch,
            out,
        )
    }
}
