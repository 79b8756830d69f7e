//! Bindings of the batch sampler: `WindowSampler`, which validates its table once and then
//! gathers batches in parallel into caller-owned NumPy buffers.

use numpy::{
    PyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray, PyReadonlyArray1,
    PyReadonlyArray2, PyReadwriteArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::to_py;
use crate::relabel::{slice, slice2};
use cqdt_common::pool::install;
use cqdt_relabel::sampler::{Batch, Index, StepData, Steps, Table, WindowMode};
use cqdt_relabel::windows;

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

/// `out[key]` like `out_array` when the caller asked for it (an optional buffer).
fn optional_out<'py, T: numpy::Element>(
    out: &Bound<'py, PyDict>,
    key: &str,
    shape: &[usize],
) -> PyResult<Option<PyReadwriteArrayDyn<'py, T>>> {
    match out.contains(key)? {
        true => out_array(out, key, shape).map(Some),
        false => Ok(None),
    }
}

/// Borrow one of the sampler's own step arrays read-only (an error, not a panic, while
/// something else holds it writable).
fn read<'py, T: numpy::Element, D: numpy::ndarray::Dimension>(
    py: Python<'py>,
    array: &Py<PyArray<T, D>>,
    name: &str,
) -> PyResult<PyReadonlyArray<'py, T, D>> {
    array
        .bind(py)
        .try_readonly()
        .map_err(|e| PyValueError::new_err(format!("{name}: cannot be read now ({e})")))
}

/// The Rust side of `cqdt.SequenceSampler`: the trajectory table and weights copied and
/// validated once at construction, and references to the per-step arrays, which each batch
/// borrows read-only (their lengths re-checked, O(1)) while it fills the caller's buffers.
#[pyclass(module = "cqdt._relabel", frozen)]
pub(crate) struct WindowSampler {
    index: Index,
    observations: Py<PyArray2<f32>>,
    actions: Py<PyArray2<f32>>,
    rewards: Py<PyArray1<f32>>,
    costs: Py<PyArray1<f32>>,
    rtg_labels: Py<PyArray1<f32>>,
    ctg_labels: Py<PyArray1<f32>>,
    k: usize,
    mode: WindowMode,
    seed: u64,
}

#[pymethods]
impl WindowSampler {
    /// `arrays`: the dict of `RelabeledDataset.sampler_arrays()`; `weights`: one per table
    /// row (None: uniform); `full_windows`: Algorithm 5's full windows, else OSRL's.
    #[new]
    #[pyo3(signature = (arrays, k, full_windows, seed, weights=None))]
    fn new(
        py: Python<'_>,
        arrays: SamplerArrays<'_>,
        k: usize,
        full_windows: bool,
        seed: u64,
        weights: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<Self> {
        windows::check_k(k).map_err(|e| to_py(py, e))?;
        let (steps, table) = arrays.views()?;
        let w = match &weights {
            Some(w) => Some(slice(w, "weights")?),
            None => None,
        };
        let index = py
            .detach(|| Index::new(&steps, &table, w))
            .map_err(|e| to_py(py, e))?;
        let own2 = |a: &PyReadonlyArray2<'_, f32>| (**a).clone().unbind();
        let own1 = |a: &PyReadonlyArray1<'_, f32>| (**a).clone().unbind();
        Ok(WindowSampler {
            index,
            observations: own2(&arrays.observations),
            actions: own2(&arrays.actions),
            rewards: own1(&arrays.rewards),
            costs: own1(&arrays.costs),
            rtg_labels: own1(&arrays.rtg_labels),
            ctg_labels: own1(&arrays.ctg_labels),
            k,
            mode: if full_windows {
                WindowMode::Full
            } else {
                WindowMode::Osrl
            },
            seed,
        })
    }

    /// Rows of the trajectory table.
    #[getter]
    fn n_traj(&self) -> usize {
        self.index.n_traj()
    }

    /// Fill the caller's batch buffers (see `SequenceSampler.buffers`) with batch number
    /// `batch_index`, in place and in parallel, the GIL released.
    #[pyo3(signature = (batch_index, out, num_threads=0))]
    fn sample_into(
        &self,
        py: Python<'_>,
        batch_index: u64,
        out: Bound<'_, PyDict>,
        num_threads: usize,
    ) -> PyResult<()> {
        // Inputs first: an output buffer that is one of them then fails to borrow writable.
        let obs = read(py, &self.observations, "observations")?;
        let act = read(py, &self.actions, "actions")?;
        let rewards = read(py, &self.rewards, "rewards")?;
        let costs = read(py, &self.costs, "costs")?;
        let rtg = read(py, &self.rtg_labels, "rtg_labels")?;
        let ctg = read(py, &self.ctg_labels, "ctg_labels")?;
        let data = StepData {
            obs: slice2(&obs, "observations")?,
            act: slice2(&act, "actions")?,
            rewards: slice(&rewards, "rewards")?,
            costs: slice(&costs, "costs")?,
            rtg_labels: slice(&rtg, "rtg_labels")?,
            ctg_labels: slice(&ctg, "ctg_labels")?,
        };
        let k = self.k;
        let mask_any = out
            .get_item("mask")?
            .ok_or_else(|| PyValueError::new_err("out: missing buffer \"mask\""))?;
        let b = mask_any.getattr("shape")?.get_item(0)?.extract::<usize>()?;
        let (s, a) = self.index.dims();
        let mut states = out_array::<f32>(&out, "states", &[b, k, s])?;
        let mut actions = out_array::<f32>(&out, "actions", &[b, k, a])?;
        let mut rtg_out = out_array::<f32>(&out, "returns_to_go", &[b, k])?;
        let mut ctg_out = out_array::<f32>(&out, "costs_to_go", &[b, k])?;
        let mut rewards_out = optional_out::<f32>(&out, "rewards", &[b, k])?;
        let mut costs_out = out_array::<f32>(&out, "costs", &[b, k])?;
        let mut timesteps = out_array::<i64>(&out, "timesteps", &[b, k])?;
        let mut mask = out_array::<f32>(&out, "mask", &[b, k])?;
        let mut episode_cost = optional_out::<f32>(&out, "episode_cost", &[b])?;
        let batch = Batch {
            states: states.as_slice_mut()?,
            actions: actions.as_slice_mut()?,
            rtg: rtg_out.as_slice_mut()?,
            ctg: ctg_out.as_slice_mut()?,
            rewards: rewards_out.as_mut().map(|a| a.as_slice_mut()).transpose()?,
            costs: costs_out.as_slice_mut()?,
            timesteps: timesteps.as_slice_mut()?,
            mask: mask.as_slice_mut()?,
            episode_cost: episode_cost
                .as_mut()
                .map(|a| a.as_slice_mut())
                .transpose()?,
        };
        let (index, mode, seed) = (&self.index, self.mode, self.seed);
        py.detach(|| {
            install(num_threads, || {
                index.sample(&data, k, mode, seed, batch_index, batch)
            })
        })
        .map_err(|e| to_py(py, e))
    }
}
