//! Bindings of the batch sampler: trajectory weights → CDF, one-time validation of the
//! borrowed arrays, and the parallel gather into caller-owned NumPy buffers.

use numpy::{
    IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadwriteArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::to_py;
use crate::relabel::{slice, slice2};
use cqdt_common::pool::install;
use cqdt_relabel::sampler::{self, Batch, Steps, Table, WindowMode};
use cqdt_relabel::windows;

#[pyfunction]
pub(crate) fn build_cdf<'py>(
    py: Python<'py>,
    weights: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let w = slice(&weights, "weights")?;
    let cdf = sampler::build_cdf(w).map_err(|e| to_py(py, e))?;
    Ok(cdf.into_pyarray(py))
}

/// Borrowed arrays of one sampler, grouped so the signature stays readable.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub(crate) struct SamplerArrays<'py> {
    observations: PyReadonlyArray2<'py, f32>,
    actions: PyReadonlyArray2<'py, f32>,
    rewards: PyReadonlyArray1<'py, f32>,
    costs: PyReadonlyArray1<'py, f32>,
    offsets: PyReadonlyArray1<'py, i64>,
    rtg_labels: PyReadonlyArray1<'py, f32>,
    ctg_labels: PyReadonlyArray1<'py, f32>,
    source: PyReadonlyArray1<'py, i64>,
    label_start: PyReadonlyArray1<'py, i64>,
    delta_rtg: PyReadonlyArray1<'py, f32>,
    delta_ctg: PyReadonlyArray1<'py, f32>,
}

impl<'py> SamplerArrays<'py> {
    fn views(&self) -> PyResult<(Steps<'_>, Table<'_>)> {
        let steps = Steps {
            obs: slice2(&self.observations, "observations")?,
            obs_dim: self.observations.shape()[1],
            act: slice2(&self.actions, "actions")?,
            act_dim: self.actions.shape()[1],
            rewards: slice(&self.rewards, "rewards")?,
            costs: slice(&self.costs, "costs")?,
            offsets: slice(&self.offsets, "offsets")?,
            rtg_labels: slice(&self.rtg_labels, "rtg_labels")?,
            ctg_labels: slice(&self.ctg_labels, "ctg_labels")?,
        };
        let table = Table {
            source: slice(&self.source, "source")?,
            label_start: slice(&self.label_start, "label_start")?,
            delta_rtg: slice(&self.delta_rtg, "delta_rtg")?,
            delta_ctg: slice(&self.delta_ctg, "delta_ctg")?,
        };
        Ok((steps, table))
    }
}

#[pyfunction]
pub(crate) fn validate_sampler<'py>(py: Python<'py>, arrays: SamplerArrays<'py>) -> PyResult<()> {
    let (steps, table) = arrays.views()?;
    py.detach(|| sampler::validate(&steps, &table))
        .map_err(|e| to_py(py, e))
}

/// Borrow `out[key]` writable and check its shape.
fn out_array<'py, T: numpy::Element>(
    out: &Bound<'py, PyDict>,
    key: &str,
    shape: &[usize],
) -> PyResult<PyReadwriteArrayDyn<'py, T>> {
    let item = out
        .get_item(key)?
        .ok_or_else(|| PyValueError::new_err(format!("out: missing buffer {key:?}")))?;
    let array = item
        .cast_into::<PyArrayDyn<T>>()
        .map_err(|_| PyValueError::new_err(format!("out[{key:?}]: wrong dtype")))?;
    // A read-only array, or one that another buffer of `out` already borrows (the same
    // array under two keys), is an error here, not the panic of numpy's `extract`.
    let arr = array.try_readwrite().map_err(|e| {
        PyValueError::new_err(format!(
            "out[{key:?}]: not writable, or shared with another buffer ({e})"
        ))
    })?;
    if arr.shape() != shape || !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "out[{key:?}]: expected a C-contiguous array of shape {shape:?}, got {:?}",
            arr.shape()
        )));
    }
    Ok(arr)
}

/// Fill the caller's batch buffers (see `SequenceSampler.buffers`) in place, in parallel.
#[pyfunction]
#[pyo3(signature = (arrays, cdf, k, full_windows, seed, batch_index, out, num_threads=0))]
pub(crate) fn sample_windows_into<'py>(
    py: Python<'py>,
    arrays: SamplerArrays<'py>,
    cdf: Option<PyReadonlyArray1<'py, f64>>,
    k: usize,
    full_windows: bool,
    seed: u64,
    batch_index: u64,
    out: Bound<'py, PyDict>,
    num_threads: usize,
) -> PyResult<()> {
    let (steps, table) = arrays.views()?;
    let cdf_slice = match &cdf {
        Some(c) => Some(slice(c, "cdf")?),
        None => None,
    };
    windows::check_k(k).map_err(|e| to_py(py, e))?;
    let mask_any = out
        .get_item("mask")?
        .ok_or_else(|| PyValueError::new_err("out: missing buffer \"mask\""))?;
    let b = mask_any.getattr("shape")?.get_item(0)?.extract::<usize>()?;
    let (s, a) = (steps.obs_dim, steps.act_dim);
    let mut states = out_array::<f32>(&out, "states", &[b, k, s])?;
    let mut actions = out_array::<f32>(&out, "actions", &[b, k, a])?;
    let mut rtg = out_array::<f32>(&out, "returns_to_go", &[b, k])?;
    let mut ctg = out_array::<f32>(&out, "costs_to_go", &[b, k])?;
    let mut rewards = out_array::<f32>(&out, "rewards", &[b, k])?;
    let mut costs = out_array::<f32>(&out, "costs", &[b, k])?;
    let mut timesteps = out_array::<i64>(&out, "timesteps", &[b, k])?;
    let mut mask = out_array::<f32>(&out, "mask", &[b, k])?;
    let mut episode_cost = out_array::<f32>(&out, "episode_cost", &[b])?;
    let batch = Batch {
        states: states.as_slice_mut()?,
        actions: actions.as_slice_mut()?,
        rtg: rtg.as_slice_mut()?,
        ctg: ctg.as_slice_mut()?,
        rewards: rewards.as_slice_mut()?,
        costs: costs.as_slice_mut()?,
        timesteps: timesteps.as_slice_mut()?,
        mask: mask.as_slice_mut()?,
        episode_cost: episode_cost.as_slice_mut()?,
    };
    let mode = if full_windows {
        WindowMode::Full
    } else {
        WindowMode::Osrl
    };
    py.detach(|| {
        install(num_threads, || {
            sampler::sample_batch(&steps, &table, cdf_slice, k, mode, seed, batch_index, batch)
        })
    })
    .map_err(|e| to_py(py, e))
}
