"""Typed stubs of the Rust extension `cqdt._native` (crates/python): cqdt's version, its
exception hierarchy (re-exported by `cqdt.errors`) and two submodules, `cqdt._relabel`
(the data path) and `cqdt._kernels` (the trainer's kernels), each with its own stub."""

from cqdt import _kernels as _kernels
from cqdt import _relabel as _relabel

__all__ = [
    "CQDTError",
    "CheckpointError",
    "ConfigError",
    "InvalidDatasetError",
    "NonFiniteError",
    "__version__",
    "_kernels",
    "_relabel",
]
__version__: str

class CQDTError(Exception): ...
class InvalidDatasetError(CQDTError, ValueError): ...
class ConfigError(CQDTError, ValueError): ...
class CheckpointError(CQDTError): ...
class NonFiniteError(CQDTError, FloatingPointError): ...
