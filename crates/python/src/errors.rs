//! cqdt's exception hierarchy, defined once, here: `CQDTError` and its four families.
//!
//! Why in Rust: the core's errors must raise the same classes that the Python layers raise
//! and users catch, without looking a class up by name at error time. The families also
//! derive from the builtin a caller would try first (`except ValueError`), which needs two
//! bases, so they are made with `type(name, bases, namespace)` once per process rather than
//! with `create_exception!`, which takes one. `cqdt.errors` re-exports them.

use pyo3::exceptions::{PyException, PyFloatingPointError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

use cqdt_common::error::Error;

/// A base of one of the classes.
#[derive(Clone, Copy)]
enum Parent {
    Cqdt,
    Exception,
    ValueError,
    FloatingPointError,
}

impl Parent {
    fn class<'py>(self, py: Python<'py>) -> PyResult<Bound<'py, PyType>> {
        Ok(match self {
            Parent::Cqdt => BASE.class(py)?,
            Parent::Exception => py.get_type::<PyException>(),
            Parent::ValueError => py.get_type::<PyValueError>(),
            Parent::FloatingPointError => py.get_type::<PyFloatingPointError>(),
        })
    }
}

/// One class of the hierarchy: its name, docstring and bases, made once per process.
struct Family {
    name: &'static str,
    doc: &'static str,
    parents: &'static [Parent],
    cell: PyOnceLock<Py<PyType>>,
}

static BASE: Family = Family {
    name: "CQDTError",
    doc: "Base class of every error cqdt raises on purpose.",
    parents: &[Parent::Exception],
    cell: PyOnceLock::new(),
};
static INVALID_DATASET: Family = Family {
    name: "InvalidDatasetError",
    doc: "A dataset, label array or option is malformed; the message names field and index.",
    parents: &[Parent::Cqdt, Parent::ValueError],
    cell: PyOnceLock::new(),
};
static CONFIG: Family = Family {
    name: "ConfigError",
    doc: "A configuration value is out of range or inconsistent with the data.",
    parents: &[Parent::Cqdt, Parent::ValueError],
    cell: PyOnceLock::new(),
};
static CHECKPOINT: Family = Family {
    name: "CheckpointError",
    doc: "A checkpoint is missing, corrupt, or from an incompatible version or dataset.",
    parents: &[Parent::Cqdt],
    cell: PyOnceLock::new(),
};
static NON_FINITE: Family = Family {
    name: "NonFiniteError",
    doc: "Training produced a NaN or infinite loss, gradient or parameter; the message names \
          the step and the quantity, and the run's last checkpoint (saved before it) is kept.",
    parents: &[Parent::Cqdt, Parent::FloatingPointError],
    cell: PyOnceLock::new(),
};

const FAMILIES: [&Family; 5] = [&BASE, &INVALID_DATASET, &CONFIG, &CHECKPOINT, &NON_FINITE];

impl Family {
    /// The class: `type(name, parents, {"__doc__": doc, "__module__": "cqdt.errors"})`.
    fn class<'py>(&'static self, py: Python<'py>) -> PyResult<Bound<'py, PyType>> {
        let class = self.cell.get_or_try_init(py, || -> PyResult<Py<PyType>> {
            let parents = self
                .parents
                .iter()
                .map(|p| p.class(py))
                .collect::<PyResult<Vec<_>>>()?;
            let namespace = PyDict::new(py);
            namespace.set_item("__doc__", self.doc)?;
            namespace.set_item("__module__", "cqdt.errors")?;
            let made = py.get_type::<PyType>().call1((
                self.name,
                PyTuple::new(py, parents)?,
                namespace,
            ))?;
            Ok(made.cast_into::<PyType>()?.unbind())
        })?;
        Ok(class.bind(py).clone())
    }
}

/// A core error as `cqdt.InvalidDatasetError` (a `ValueError` should the class fail to be
/// made, which only an interpreter out of memory would do).
pub(crate) fn to_py(py: Python<'_>, err: Error) -> PyErr {
    let msg = err.to_string();
    match INVALID_DATASET.class(py) {
        Ok(class) => PyErr::from_type(class, msg),
        Err(_) => PyValueError::new_err(msg),
    }
}

/// Add every class of the hierarchy to `m` under its name.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    for family in FAMILIES {
        m.add(family.name, family.class(m.py())?)?;
    }
    Ok(())
}
