//! Bindings of the CDT trainer's kernels: fused dropout, attention softmax and LayerNorm on
//! flat float32 or bf16 arrays, and the switch to torch's OpenMP team.

use numpy::PyArrayMethods;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::errors::to_py;
use cqdt_common::pool::install;
use cqdt_kernels::masks::Bf16;

/// A flat float32 or bf16 (int16 bit pattern) array, read-only or writable.
enum Flat<'py> {
    F32(numpy::PyReadonlyArray1<'py, f32>),
    Bf16(numpy::PyReadonlyArray1<'py, i16>),
}

enum FlatMut<'py> {
    F32(numpy::PyReadwriteArray1<'py, f32>),
    Bf16(numpy::PyReadwriteArray1<'py, i16>),
}

fn dtype_error(name: &str) -> PyErr {
    PyValueError::new_err(format!(
        "{name}: expected a 1-D C-contiguous float32 array or int16 (bf16 bits) array"
    ))
}

/// A read-only borrow that errors (instead of panicking) when `a` is being written by
/// another argument of the same call.
fn ro<'py, T: numpy::Element>(
    a: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<Option<numpy::PyReadonlyArray1<'py, T>>> {
    let Ok(arr) = a.cast::<numpy::PyArray1<T>>() else {
        return Ok(None);
    };
    arr.try_readonly().map(Some).map_err(|e| {
        PyValueError::new_err(format!("{name}: shared with a buffer being written ({e})"))
    })
}

/// A writable borrow that errors (instead of panicking) on a read-only array or one that
/// another argument of the same call already borrows.
fn rw<'py, T: numpy::Element>(
    a: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<Option<numpy::PyReadwriteArray1<'py, T>>> {
    let Ok(arr) = a.cast::<numpy::PyArray1<T>>() else {
        return Ok(None);
    };
    arr.try_readwrite().map(Some).map_err(|e| {
        PyValueError::new_err(format!(
            "{name}: not writable, or shared with another argument ({e})"
        ))
    })
}

/// A 1-D float32 array argument, read-only.
fn ro_f32<'py>(a: &Bound<'py, PyAny>, name: &str) -> PyResult<numpy::PyReadonlyArray1<'py, f32>> {
    ro(a, name)?
        .ok_or_else(|| PyValueError::new_err(format!("{name}: expected a 1-D float32 array")))
}

/// A 1-D float32 array argument, written.
fn rw_f32<'py>(a: &Bound<'py, PyAny>, name: &str) -> PyResult<numpy::PyReadwriteArray1<'py, f32>> {
    rw(a, name)?
        .ok_or_else(|| PyValueError::new_err(format!("{name}: expected a 1-D float32 array")))
}

fn flat<'py>(a: &Bound<'py, PyAny>, name: &str) -> PyResult<Flat<'py>> {
    if let Some(v) = ro::<f32>(a, name)? {
        return Ok(Flat::F32(v));
    }
    ro::<i16>(a, name)?
        .map(Flat::Bf16)
        .ok_or_else(|| dtype_error(name))
}

fn flat_mut<'py>(a: &Bound<'py, PyAny>, name: &str) -> PyResult<FlatMut<'py>> {
    if let Some(v) = rw::<f32>(a, name)? {
        return Ok(FlatMut::F32(v));
    }
    rw::<i16>(a, name)?
        .map(FlatMut::Bf16)
        .ok_or_else(|| dtype_error(name))
}

fn as_bf16(v: &[i16]) -> &[Bf16] {
    // SAFETY: Bf16 is a repr(transparent) u16, which has i16's size and alignment.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast(), v.len()) }
}

fn as_bf16_mut(v: &mut [i16]) -> &mut [Bf16] {
    // SAFETY: as in `as_bf16`; the borrow is unique.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast(), v.len()) }
}

fn contiguous<R>(r: Result<R, numpy::AsSliceError>, name: &str) -> PyResult<R> {
    r.map_err(|_| PyValueError::new_err(format!("{name}: array must be C-contiguous")))
}

/// Inverted dropout in one pass, GIL released: `out = input * keep / (1 - p)`, or with
/// `residual` (float32) `out = residual + input * keep / (1 - p)` (then `out` is float32).
/// Arrays are flat float32 or bf16 bit patterns (int16); the mask is a function of `seed`.
#[pyfunction]
#[pyo3(signature = (input, out, p, seed, residual=None, num_threads=0))]
pub(super) fn dropout_apply<'py>(
    py: Python<'py>,
    input: Bound<'py, PyAny>,
    out: Bound<'py, PyAny>,
    p: f64,
    seed: u64,
    residual: Option<Bound<'py, PyAny>>,
    num_threads: usize,
) -> PyResult<()> {
    use cqdt_kernels::masks::{dropout, dropout_add};
    let inp = flat(&input, "input")?;
    let mut dst = flat_mut(&out, "out")?;
    let residual = residual.map(|r| ro_f32(&r, "residual")).transpose()?;
    let result = match (&inp, &mut dst, &residual) {
        (Flat::F32(i), FlatMut::F32(o), None) => {
            let (i, o) = (
                contiguous(i.as_slice(), "input")?,
                contiguous(o.as_slice_mut(), "out")?,
            );
            py.detach(|| install(num_threads, || dropout(i, o, p, seed)))
        }
        (Flat::F32(i), FlatMut::Bf16(o), None) => {
            let i = contiguous(i.as_slice(), "input")?;
            let o = as_bf16_mut(contiguous(o.as_slice_mut(), "out")?);
            py.detach(|| install(num_threads, || dropout(i, o, p, seed)))
        }
        (Flat::Bf16(i), FlatMut::F32(o), None) => {
            let i = as_bf16(contiguous(i.as_slice(), "input")?);
            let o = contiguous(o.as_slice_mut(), "out")?;
            py.detach(|| install(num_threads, || dropout(i, o, p, seed)))
        }
        (Flat::Bf16(i), FlatMut::Bf16(o), None) => {
            let i = as_bf16(contiguous(i.as_slice(), "input")?);
            let o = as_bf16_mut(contiguous(o.as_slice_mut(), "out")?);
            py.detach(|| install(num_threads, || dropout(i, o, p, seed)))
        }
        (h, FlatMut::F32(o), Some(x)) => {
            let x = contiguous(x.as_slice(), "residual")?;
            let o = contiguous(o.as_slice_mut(), "out")?;
            match h {
                Flat::F32(h) => {
                    let h = contiguous(h.as_slice(), "input")?;
                    py.detach(|| install(num_threads, || dropout_add(x, h, o, p, seed)))
                }
                Flat::Bf16(h) => {
                    let h = as_bf16(contiguous(h.as_slice(), "input")?);
                    py.detach(|| install(num_threads, || dropout_add(x, h, o, p, seed)))
                }
            }
        }
        (_, FlatMut::Bf16(_), Some(_)) => {
            return Err(PyValueError::new_err(
                "out: must be float32 when residual is given",
            ))
        }
    };
    result.map_err(|e| to_py(py, e))
}

/// Attention weights in place: `scores` (rows of `n`, float32 or bf16 bits) becomes
/// `dropout(softmax(scores))`, `probs` (float32) the softmax; GIL released.
#[pyfunction]
#[pyo3(signature = (scores, probs, n, p, seed, num_threads=0))]
pub(super) fn softmax_dropout<'py>(
    py: Python<'py>,
    scores: Bound<'py, PyAny>,
    probs: Bound<'py, PyAny>,
    n: usize,
    p: f64,
    seed: u64,
    num_threads: usize,
) -> PyResult<()> {
    use cqdt_kernels::softmax::softmax_dropout as fused;
    let mut probs = rw_f32(&probs, "probs")?;
    let pr = contiguous(probs.as_slice_mut(), "probs")?;
    let result = match flat_mut(&scores, "scores")? {
        FlatMut::F32(mut s) => {
            let s = contiguous(s.as_slice_mut(), "scores")?;
            py.detach(|| install(num_threads, || fused(s, pr, n, p, seed)))
        }
        FlatMut::Bf16(mut s) => {
            let s = as_bf16_mut(contiguous(s.as_slice_mut(), "scores")?);
            py.detach(|| install(num_threads, || fused(s, pr, n, p, seed)))
        }
    };
    result.map_err(|e| to_py(py, e))
}

/// The scores' gradient from the dropped weights' gradient `grad` and the saved float32
/// `probs`, into `out` (float32 or bf16 bits, like `grad`); GIL released.
#[pyfunction]
#[pyo3(signature = (grad, probs, out, n, p, seed, num_threads=0))]
pub(super) fn softmax_dropout_backward<'py>(
    py: Python<'py>,
    grad: Bound<'py, PyAny>,
    probs: Bound<'py, PyAny>,
    out: Bound<'py, PyAny>,
    n: usize,
    p: f64,
    seed: u64,
    num_threads: usize,
) -> PyResult<()> {
    use cqdt_kernels::softmax::softmax_dropout_backward as fused;
    let probs = ro_f32(&probs, "probs")?;
    let pr = contiguous(probs.as_slice(), "probs")?;
    let g = flat(&grad, "grad")?;
    let mut dst = flat_mut(&out, "out")?;
    let result = match (&g, &mut dst) {
        (Flat::F32(g), FlatMut::F32(o)) => {
            let (g, o) = (
                contiguous(g.as_slice(), "grad")?,
                contiguous(o.as_slice_mut(), "out")?,
            );
            py.detach(|| install(num_threads, || fused(g, pr, o, n, p, seed)))
        }
        (Flat::Bf16(g), FlatMut::Bf16(o)) => {
            let g = as_bf16(contiguous(g.as_slice(), "grad")?);
            let o = as_bf16_mut(contiguous(o.as_slice_mut(), "out")?);
            py.detach(|| install(num_threads, || fused(g, pr, o, n, p, seed)))
        }
        (Flat::F32(g), FlatMut::Bf16(o)) => {
            let g = contiguous(g.as_slice(), "grad")?;
            let o = as_bf16_mut(contiguous(o.as_slice_mut(), "out")?);
            py.detach(|| install(num_threads, || fused(g, pr, o, n, p, seed)))
        }
        (Flat::Bf16(g), FlatMut::F32(o)) => {
            let g = as_bf16(contiguous(g.as_slice(), "grad")?);
            let o = contiguous(o.as_slice_mut(), "out")?;
            py.detach(|| install(num_threads, || fused(g, pr, o, n, p, seed)))
        }
    };
    result.map_err(|e| to_py(py, e))
}

/// Run the training kernels' parallel loops on the team of the OpenMP runtime that `host`
/// (the path or soname of a library loaded in this process) links; returns the runtime's
/// path. ValueError, loops left on rayon, when `host` is not loaded, links no runtime, or
/// several runtimes are loaded. `cqdt.runtime.share_openmp_team` calls it with torch's.
#[pyfunction]
pub(super) fn use_openmp_team(host: &str) -> PyResult<String> {
    if host.is_empty() {
        // dlopen("") would mean the main program, i.e. whatever the global scope holds
        return Err(PyValueError::new_err(
            "use_openmp_team: host must name a library",
        ));
    }
    let host = std::ffi::CString::new(host)
        .map_err(|_| PyValueError::new_err("use_openmp_team: host contains a NUL byte"))?;
    cqdt_kernels::team::use_openmp_team(&host)
        .map_err(|why| PyValueError::new_err(format!("use_openmp_team: {why}")))
}

/// Run the training kernels' parallel loops on rayon again.
#[pyfunction]
pub(super) fn use_rayon() {
    cqdt_kernels::team::use_rayon()
}

/// The OpenMP runtimes loaded in this process, by path (libgomp, libiomp5, libomp).
#[pyfunction]
pub(super) fn loaded_openmp_runtimes() -> Vec<String> {
    cqdt_kernels::team::loaded_runtimes()
}

/// The loops the kernels run now: "avx512" or "portable" (`cqdt.runtime.kernel_path`).
#[pyfunction]
pub(super) fn kernel_path() -> &'static str {
    cqdt_kernels::isa::active().name()
}

/// Force the kernels' portable loops for the whole process (`False`: detect again);
/// overrides `CQDT_KERNELS`.
#[pyfunction]
pub(super) fn force_portable_kernels(portable: bool) {
    cqdt_kernels::isa::force_portable(portable)
}

/// The CPU features the AVX-512 loops are compiled for (all must be present to use them).
#[pyfunction]
pub(super) fn avx512_features() -> Vec<&'static str> {
    cqdt_kernels::isa::AVX512_FEATURES.to_vec()
}

/// Whether the kernels' loops run on a registered OpenMP team.
#[pyfunction]
pub(super) fn uses_openmp_team() -> bool {
    cqdt_kernels::team::uses_openmp()
}

/// LayerNorm of the rows of `x` (float32) into `out` (float32 or bf16 bits), with each
/// row's mean and 1 / std into `mean`, `rstd`; GIL released.
#[pyfunction]
#[pyo3(signature = (x, d, gamma, beta, eps, out, mean, rstd, num_threads=0))]
pub(super) fn layer_norm<'py>(
    py: Python<'py>,
    x: Bound<'py, PyAny>,
    d: usize,
    gamma: Bound<'py, PyAny>,
    beta: Bound<'py, PyAny>,
    eps: f32,
    out: Bound<'py, PyAny>,
    mean: Bound<'py, PyAny>,
    rstd: Bound<'py, PyAny>,
    num_threads: usize,
) -> PyResult<()> {
    use cqdt_kernels::layernorm::layer_norm as run;
    let (x, gamma, beta) = (
        ro_f32(&x, "x")?,
        ro_f32(&gamma, "gamma")?,
        ro_f32(&beta, "beta")?,
    );
    let (mut mean, mut rstd) = (rw_f32(&mean, "mean")?, rw_f32(&rstd, "rstd")?);
    let x = contiguous(x.as_slice(), "x")?;
    let (w, b) = (
        contiguous(gamma.as_slice(), "gamma")?,
        contiguous(beta.as_slice(), "beta")?,
    );
    let m = contiguous(mean.as_slice_mut(), "mean")?;
    let r = contiguous(rstd.as_slice_mut(), "rstd")?;
    let result = match flat_mut(&out, "out")? {
        FlatMut::F32(mut o) => {
            let o = contiguous(o.as_slice_mut(), "out")?;
            py.detach(|| install(num_threads, || run(x, d, w, b, eps, o, m, r)))
        }
        FlatMut::Bf16(mut o) => {
            let o = as_bf16_mut(contiguous(o.as_slice_mut(), "out")?);
            py.detach(|| install(num_threads, || run(x, d, w, b, eps, o, m, r)))
        }
    };
    result.map_err(|e| to_py(py, e))
}

/// Gradients of `layer_norm` from `dy` (float32 or bf16 bits): `dx`, `dgamma`, `dbeta`
/// (float32, overwritten); GIL released.
#[pyfunction]
#[pyo3(signature = (dy, x, d, gamma, mean, rstd, dx, dgamma, dbeta, num_threads=0))]
pub(super) fn layer_norm_backward<'py>(
    py: Python<'py>,
    dy: Bound<'py, PyAny>,
    x: Bound<'py, PyAny>,
    d: usize,
    gamma: Bound<'py, PyAny>,
    mean: Bound<'py, PyAny>,
    rstd: Bound<'py, PyAny>,
    dx: Bound<'py, PyAny>,
    dgamma: Bound<'py, PyAny>,
    dbeta: Bound<'py, PyAny>,
    num_threads: usize,
) -> PyResult<()> {
    use cqdt_kernels::layernorm::{layer_norm_backward as run, Moments};
    let (x, gamma) = (ro_f32(&x, "x")?, ro_f32(&gamma, "gamma")?);
    let (mean, rstd) = (ro_f32(&mean, "mean")?, ro_f32(&rstd, "rstd")?);
    let mut dx = rw_f32(&dx, "dx")?;
    let mut dgamma = rw_f32(&dgamma, "dgamma")?;
    let mut dbeta = rw_f32(&dbeta, "dbeta")?;
    let x = contiguous(x.as_slice(), "x")?;
    let w = contiguous(gamma.as_slice(), "gamma")?;
    let moments = Moments {
        mean: contiguous(mean.as_slice(), "mean")?,
        rstd: contiguous(rstd.as_slice(), "rstd")?,
    };
    let dx = contiguous(dx.as_slice_mut(), "dx")?;
    let dw = contiguous(dgamma.as_slice_mut(), "dgamma")?;
    let db = contiguous(dbeta.as_slice_mut(), "dbeta")?;
    let result = match flat(&dy, "dy")? {
        Flat::F32(g) => {
            let g = contiguous(g.as_slice(), "dy")?;
            py.detach(|| install(num_threads, || run(g, x, d, w, moments, dx, dw, db)))
        }
        Flat::Bf16(g) => {
            let g = as_bf16(contiguous(g.as_slice(), "dy")?);
            py.detach(|| install(num_threads, || run(g, x, d, w, moments, dx, dw, db)))
        }
    };
    result.map_err(|e| to_py(py, e))
}

/// Add the kernels' functions to `m` (`cqdt._kernels`).
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(dropout_apply, m)?)?;
    m.add_function(wrap_pyfunction!(softmax_dropout, m)?)?;
    m.add_function(wrap_pyfunction!(softmax_dropout_backward, m)?)?;
    m.add_function(wrap_pyfunction!(layer_norm, m)?)?;
    m.add_function(wrap_pyfunction!(layer_norm_backward, m)?)?;
    m.add_function(wrap_pyfunction!(use_openmp_team, m)?)?;
    m.add_function(wrap_pyfunction!(use_rayon, m)?)?;
    m.add_function(wrap_pyfunction!(uses_openmp_team, m)?)?;
    m.add_function(wrap_pyfunction!(loaded_openmp_runtimes, m)?)?;
    m.add_function(wrap_pyfunction!(kernel_path, m)?)?;
    m.add_function(wrap_pyfunction!(force_portable_kernels, m)?)?;
    m.add_function(wrap_pyfunction!(avx512_features, m)?)?;
    Ok(())
}
