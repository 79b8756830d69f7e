"""Exception hierarchy shared by the Rust core and the Python layers.

The classes are defined once, in the extension (crates/python/src/errors.rs), so the Rust
core raises the very classes users catch; catch one family (`CQDTError`) whatever layer
raised it. Each family also derives from the builtin a caller would try first:

- `InvalidDatasetError(CQDTError, ValueError)`: a dataset, label array or option is
  malformed; the message names field and index.
- `ConfigError(CQDTError, ValueError)`: a configuration value is out of range or
  inconsistent with the data.
- `CheckpointError(CQDTError)`: a checkpoint is missing, corrupt, or from an incompatible
  version or dataset.
- `NonFiniteError(CQDTError, FloatingPointError)`: training produced a NaN or infinite
  loss, gradient or parameter; the message names the step and the quantity, and the run's
  last checkpoint (saved before it) is kept.
"""

from cqdt._native import (
    CheckpointError,
    ConfigError,
    CQDTError,
    InvalidDatasetError,
    NonFiniteError,
)

__all__ = ["CQDTError", "CheckpointError", "ConfigError", "InvalidDatasetError", "NonFiniteError"]
