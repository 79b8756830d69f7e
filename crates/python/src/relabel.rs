//! Bindings of the data path (`cqdt-relabel`), registered as `cqdt._relabel`. Each
//! function borrows NumPy arrays read-only, releases the GIL for the work, and returns
//! owned NumPy arrays; core errors become `cqdt.InvalidDatasetError`.

use numpy::{
    IntoPyArray, PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use cqdt_common::error::Error;
use cqdt_common::pool::install;
use cqdt_relabel::episodes::{self, Tail};
use cqdt_relabel::near_pf;
use cqdt_relabel::osrl_pf::{self, OsrlOptions};
use cqdt_relabel::pareto::{self, Augment};
use cqdt_relabel::relabel::{self, CtgFloor, Mode, Rule};
use cqdt_relabel::windows;

use crate::errors::to_py;
use crate::sampler;

/// Number of critic rows m, which `q_r` and `q_c` must share.
fn critic_rows(
    py: Python<'_>,
    q_r: &PyReadonlyArray2<'_, f32>,
    q_c: &PyReadonlyArray2<'_, f32>,
) -> PyResult<usize> {
    let (m, m_c) = (q_r.shape()[0], q_c.shape()[0]);
    if m_c != m {
        return Err(to_py(
            py,
            Error::Length {
                field: "q_c (rows, one per kappa)",
                expected: m,
                got: m_c,
            },
        ));
    }
    Ok(m)
}

pub(crate) fn slice<'a, T: numpy::Element>(
    a: &'a PyReadonlyArray1<'_, T>,
    name: &str,
) -> PyResult<&'a [T]> {
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{name}: array must be C-contiguous")))
}

pub(crate) fn slice2<'a, T: numpy::Element>(
    a: &'a PyReadonlyArray2<'_, T>,
    name: &str,
) -> PyResult<&'a [T]> {
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{name}: array must be C-contiguous")))
}

#[pyfunction]
#[pyo3(signature = (terminals, timeouts, drop_tail))]
fn episode_offsets<'py>(
    py: Python<'py>,
    terminals: PyReadonlyArray1<'py, bool>,
    timeouts: PyReadonlyArray1<'py, bool>,
    drop_tail: bool,
) -> PyResult<(Bound<'py, PyArray1<i64>>, usize)> {
    let (te, to) = (
        slice(&terminals, "terminals")?,
        slice(&timeouts, "timeouts")?,
    );
    let tail = if drop_tail { Tail::Drop } else { Tail::Error };
    let (off, dropped) = py
        .detach(|| episodes::episode_offsets(te, to, tail))
        .map_err(|e| to_py(py, e))?;
    Ok((off.into_pyarray(py), dropped))
}

#[pyfunction]
#[pyo3(signature = (values, offsets, num_threads=0))]
fn returns_to_go<'py>(
    py: Python<'py>,
    values: PyReadonlyArray1<'py, f32>,
    offsets: PyReadonlyArray1<'py, i64>,
    num_threads: usize,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    let (v, o) = (slice(&values, "values")?, slice(&offsets, "offsets")?);
    let out = py
        .detach(|| install(num_threads, || episodes::returns_to_go(v, o)))
        .map_err(|e| to_py(py, e))?;
    Ok(out.into_pyarray(py))
}

#[pyfunction]
#[pyo3(signature = (values, offsets, gamma, num_threads=0))]
fn discounted_returns_to_go<'py>(
    py: Python<'py>,
    values: PyReadonlyArray1<'py, f32>,
    offsets: PyReadonlyArray1<'py, i64>,
    gamma: f64,
    num_threads: usize,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (v, o) = (slice(&values, "values")?, slice(&offsets, "offsets")?);
    let out = py
        .detach(|| {
            install(num_threads, || {
                episodes::discounted_returns_to_go(v, o, gamma)
            })
        })
        .map_err(|e| to_py(py, e))?;
    Ok(out.into_pyarray(py))
}

type F32Array<'py> = Bound<'py, PyArray1<f32>>;

#[pyfunction]
#[pyo3(signature = (rewards, costs, q_r, q_c, offsets, mode, num_threads=0, ctg_floor="none"))]
#[allow(clippy::too_many_arguments)]
fn label_trajectories<'py>(
    py: Python<'py>,
    rewards: PyReadonlyArray1<'py, f32>,
    costs: PyReadonlyArray1<'py, f32>,
    q_r: PyReadonlyArray2<'py, f32>,
    q_c: PyReadonlyArray2<'py, f32>,
    offsets: PyReadonlyArray1<'py, i64>,
    mode: &str,
    num_threads: usize,
    ctg_floor: &str,
) -> PyResult<(
    F32Array<'py>,
    F32Array<'py>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
)> {
    let rule = Rule {
        mode: Mode::parse(mode).map_err(|e| to_py(py, e))?,
        ctg_floor: CtgFloor::parse(ctg_floor).map_err(|e| to_py(py, e))?,
    };
    let m = critic_rows(py, &q_r, &q_c)?;
    let (r, c) = (slice(&rewards, "rewards")?, slice(&costs, "costs")?);
    let (qr, qc) = (slice2(&q_r, "q_r")?, slice2(&q_c, "q_c")?);
    let o = slice(&offsets, "offsets")?;
    let out = py
        .detach(|| install(num_threads, || relabel::label_all(r, c, qr, qc, m, o, rule)))
        .map_err(|e| to_py(py, e))?;
    Ok((
        out.rtg_labels.into_pyarray(py),
        out.ctg_labels.into_pyarray(py),
        out.kappa.into_pyarray(py),
        out.changed.into_pyarray(py),
    ))
}

#[pyfunction]
fn select_kappa<'py>(
    py: Python<'py>,
    q_c_first: PyReadonlyArray2<'py, f32>,
    cost_returns: PyReadonlyArray1<'py, f32>,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let m = q_c_first.shape()[0];
    let (q, c) = (
        slice2(&q_c_first, "q_c_first")?,
        slice(&cost_returns, "cost_returns")?,
    );
    let out = py
        .detach(|| relabel::select_kappa(q, m, c))
        .map_err(|e| to_py(py, e))?;
    Ok(out.into_pyarray(py))
}

#[pyfunction]
fn pareto_frontier<'py>(
    py: Python<'py>,
    returns: PyReadonlyArray1<'py, f32>,
    cost_returns: PyReadonlyArray1<'py, f32>,
    kappas: PyReadonlyArray1<'py, f64>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<i64>>)> {
    let (r, c) = (
        slice(&returns, "returns")?,
        slice(&cost_returns, "cost_returns")?,
    );
    let k = slice(&kappas, "kappas")?;
    let (v, i) = py
        .detach(|| pareto::pareto_frontier(r, c, k))
        .map_err(|e| to_py(py, e))?;
    Ok((v.into_pyarray(py), i.into_pyarray(py)))
}

type AugArrays<'py> = (
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
);

fn aug_arrays(py: Python<'_>, aug: Vec<Augment>) -> AugArrays<'_> {
    let src: Vec<i64> = aug.iter().map(|a| a.source as i64).collect();
    let tr: Vec<f64> = aug.iter().map(|a| a.target_return).collect();
    let tc: Vec<f64> = aug.iter().map(|a| a.target_cost).collect();
    (
        src.into_pyarray(py),
        tr.into_pyarray(py),
        tc.into_pyarray(py),
    )
}

/// Algorithm 4; with `delta`, its source drawn from the δ-band under the frontier
/// (`pf_method="near"`).
#[pyfunction]
#[pyo3(signature = (returns, cost_returns, n_samples, seed, num_threads=0, delta=None))]
fn augment_paper<'py>(
    py: Python<'py>,
    returns: PyReadonlyArray1<'py, f32>,
    cost_returns: PyReadonlyArray1<'py, f32>,
    n_samples: usize,
    seed: u64,
    num_threads: usize,
    delta: Option<f64>,
) -> PyResult<AugArrays<'py>> {
    let (r, c) = (
        slice(&returns, "returns")?,
        slice(&cost_returns, "cost_returns")?,
    );
    let aug = py
        .detach(|| {
            install(num_threads, || match delta {
                None => pareto::augment_paper(r, c, n_samples, seed),
                Some(d) => near_pf::augment_near(r, c, n_samples, d, seed),
            })
        })
        .map_err(|e| to_py(py, e))?;
    Ok(aug_arrays(py, aug))
}

/// The δ-band draw alone, for the known-answer tests: −1 where κ is below every cost.
#[pyfunction]
fn near_frontier_pick<'py>(
    py: Python<'py>,
    returns: PyReadonlyArray1<'py, f32>,
    cost_returns: PyReadonlyArray1<'py, f32>,
    kappas: PyReadonlyArray1<'py, f64>,
    u: PyReadonlyArray1<'py, f64>,
    delta: f64,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let (r, c) = (
        slice(&returns, "returns")?,
        slice(&cost_returns, "cost_returns")?,
    );
    let (k, u) = (slice(&kappas, "kappas")?, slice(&u, "u")?);
    let picks = py
        .detach(|| near_pf::near_frontier_pick(r, c, k, u, delta))
        .map_err(|e| to_py(py, e))?;
    let out: Vec<i64> = picks.iter().map(|p| p.map_or(-1, |i| i as i64)).collect();
    Ok(out.into_pyarray(py))
}

#[pyfunction]
#[pyo3(signature = (returns, cost_returns, deg, max_rew_decrease, beta, augment_percent, max_reward, min_reward, seed))]
fn augment_osrl<'py>(
    py: Python<'py>,
    returns: PyReadonlyArray1<'py, f32>,
    cost_returns: PyReadonlyArray1<'py, f32>,
    deg: usize,
    max_rew_decrease: f64,
    beta: f64,
    augment_percent: f64,
    max_reward: f64,
    min_reward: f64,
    seed: u64,
) -> PyResult<(AugArrays<'py>, usize, usize, Bound<'py, PyArray1<f64>>)> {
    let (r, c) = (
        slice(&returns, "returns")?,
        slice(&cost_returns, "cost_returns")?,
    );
    let opts = OsrlOptions {
        deg,
        max_rew_decrease,
        beta,
        augment_percent,
        max_reward,
        min_reward,
    };
    let res = py
        .detach(|| osrl_pf::augment_osrl(r, c, opts, seed))
        .map_err(|e| to_py(py, e))?;
    Ok((
        aug_arrays(py, res.augments),
        res.n_filtered,
        res.n_pareto,
        res.coefficients.into_pyarray(py),
    ))
}

#[pyfunction]
#[pyo3(signature = (rewards, costs, rtg, ctg, offsets, starts, k, num_threads=0))]
fn consistent_windows<'py>(
    py: Python<'py>,
    rewards: PyReadonlyArray1<'py, f32>,
    costs: PyReadonlyArray1<'py, f32>,
    rtg: PyReadonlyArray1<'py, f32>,
    ctg: PyReadonlyArray1<'py, f32>,
    offsets: PyReadonlyArray1<'py, i64>,
    starts: PyReadonlyArray1<'py, i64>,
    k: usize,
    num_threads: usize,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let (r, c) = (slice(&rewards, "rewards")?, slice(&costs, "costs")?);
    let (rt, ct) = (slice(&rtg, "rtg")?, slice(&ctg, "ctg")?);
    let (o, s) = (slice(&offsets, "offsets")?, slice(&starts, "starts")?);
    let b = s.len();
    let (wr, wc, wm) = py
        .detach(|| {
            install(num_threads, || {
                windows::consistent_windows(r, c, rt, ct, o, s, k)
            })
        })
        .map_err(|e| to_py(py, e))?;
    let shape = [b, k.max(1)];
    Ok((
        wr.into_pyarray(py).reshape(shape)?.into_any(),
        wc.into_pyarray(py).reshape(shape)?.into_any(),
        wm.into_pyarray(py).reshape(shape)?.into_any(),
    ))
}

/// Flat index of the first NaN/inf (or None), parallel over chunks, GIL released.
#[pyfunction]
#[pyo3(signature = (values, num_threads=0))]
fn find_non_finite<'py>(
    py: Python<'py>,
    values: PyReadonlyArray1<'py, f32>,
    num_threads: usize,
) -> PyResult<Option<usize>> {
    let v = slice(&values, "values")?;
    Ok(py.detach(|| install(num_threads, || cqdt_common::error::find_non_finite(v))))
}

/// Add the data path's functions to `m` (`cqdt._relabel`).
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?; // the one version, Cargo's
    m.add_function(wrap_pyfunction!(episode_offsets, m)?)?;
    m.add_function(wrap_pyfunction!(returns_to_go, m)?)?;
    m.add_function(wrap_pyfunction!(discounted_returns_to_go, m)?)?;
    m.add_function(wrap_pyfunction!(select_kappa, m)?)?;
    m.add_function(wrap_pyfunction!(label_trajectories, m)?)?;
    m.add_function(wrap_pyfunction!(pareto_frontier, m)?)?;
    m.add_function(wrap_pyfunction!(augment_paper, m)?)?;
    m.add_function(wrap_pyfunction!(near_frontier_pick, m)?)?;
    m.add_function(wrap_pyfunction!(augment_osrl, m)?)?;
    m.add_function(wrap_pyfunction!(consistent_windows, m)?)?;
    m.add_function(wrap_pyfunction!(find_non_finite, m)?)?;
    m.add_class::<sampler::WindowSampler>()?;
    Ok(())
}
