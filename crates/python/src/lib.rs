//! The extension module `cqdt._native`: the thin PyO3 layer over the two Rust crates.
//!
//! It registers two submodules under the names the Python package imports:
//! `cqdt._relabel` (the data path, `cqdt-relabel`) and `cqdt._kernels` (the trainer's fused
//! kernels, `cqdt-kernels`), plus the exception hierarchy (`errors`). No logic lives here:
//! each binding checks and borrows its arrays, releases the GIL and calls the core.

mod errors;
mod kernels;
mod relabel;
mod sampler;

use pyo3::prelude::*;

/// Make `cqdt.<name>` a submodule of `parent`, filled by `fill`, importable by that name.
fn submodule(
    parent: &Bound<'_, PyModule>,
    name: &str,
    fill: fn(&Bound<'_, PyModule>) -> PyResult<()>,
) -> PyResult<()> {
    let py = parent.py();
    let qualified = format!("cqdt.{name}");
    let m = PyModule::new(py, &qualified)?;
    fill(&m)?;
    parent.add(name, &m)?;
    // `import cqdt._relabel` finds it here: `cqdt/__init__.py` imports `_native` first.
    py.import("sys")?
        .getattr("modules")?
        .set_item(&qualified, &m)?;
    Ok(())
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?; // the one version, Cargo's
    errors::register(m)?;
    submodule(m, "_relabel", relabel::register)?;
    submodule(m, "_kernels", kernels::register)?;
    Ok(())
}
