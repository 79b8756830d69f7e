"""Exception hierarchy shared by the Rust core and the Python layers.

The Rust extension looks these classes up by name, so users can catch one family
(`CQDTError`) whatever layer raised it.
"""


class CQDTError(Exception):
    """Base class of every error cqdt raises on purpose."""


class InvalidDatasetError(CQDTError, ValueError):
    """A dataset, label array or option is malformed; the message names field and index."""


class ConfigError(CQDTError, ValueError):
    """A configuration value is out of range or inconsistent with the data."""


class CheckpointError(CQDTError):
    """A checkpoint is missing, corrupt, or from an incompatible version or dataset."""


class NonFiniteError(CQDTError, FloatingPointError):
    """Training produced a NaN or infinite loss, gradient or parameter; the message names the
    step and the quantity, and the run's last checkpoint (saved before it) is kept."""
