"""DSRL-format HDF5 files: read, validate, write atomically, and find the released files.

Layout (DSRL `OfflineEnv.get_dataset`): root datasets `observations`, `next_observations`,
`actions` [N, ·], `rewards`, `costs` [N] (float32) and `terminals`, `timeouts` [N] (bool); one
row per transition, trajectories back to back, each closed by a terminal or timeout flag.
The reader accepts what DSRL's reader accepts ((N, 1) columns, float64 values, uint8 flags)
and returns the canonical dtypes; anything DSRL would load as garbage is an error here.
"""

from __future__ import annotations

import errno
import os
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cqdt import _arrays
from cqdt.errors import CQDTError, InvalidDatasetError
from cqdt.io import atomic_path

FLOAT_KEYS = ("observations", "next_observations", "actions", "rewards", "costs")
FLAG_KEYS = ("terminals", "timeouts")
DSRL_KEYS = FLOAT_KEYS + FLAG_KEYS
_MATRIX_KEYS = ("observations", "next_observations", "actions")
_COLUMN_KEYS = ("rewards", "costs", "terminals", "timeouts")


class DatasetNotFoundError(CQDTError, FileNotFoundError):
    """No dataset file at the given path (or for the given task name)."""


class DatasetWriteError(CQDTError, OSError):
    """A dataset could not be written (full disk, unwritable folder); nothing was left behind."""


def _check_keys_and_kinds(data: Mapping[str, Any]) -> None:
    missing = [k for k in DSRL_KEYS if k not in data]
    if missing:
        raise InvalidDatasetError(f"dataset is missing key(s) {', '.join(missing)}")
    for key in DSRL_KEYS:
        value = data[key]
        if not isinstance(value, np.ndarray):
            raise InvalidDatasetError(f"{key}: expected a numpy array, got {type(value).__name__}")
        kind = value.dtype.kind
        if key in FLOAT_KEYS and kind != "f":
            raise InvalidDatasetError(f"{key}: dtype {value.dtype}, expected a floating type")
        if key in FLAG_KEYS and kind not in "biuf":
            raise InvalidDatasetError(f"{key}: dtype {value.dtype}, expected bool flags")


def canonicalize_dsrl(
    data: Mapping[str, Any], *, obs_dim: int | None = None, act_dim: int | None = None
) -> dict[str, np.ndarray]:
    """Cast what DSRL's reader tolerates to the canonical form, then validate.

    (N, 1) columns are squeezed, float values become float32, 0/1 flags become bool; extra
    keys are passed through. The casts are the relabel API's own (`cqdt._arrays`), so a
    file and an in-memory dict are refused in the same words. Raises
    `InvalidDatasetError` naming the field and row.
    """
    _check_keys_and_kinds(data)
    out: dict[str, np.ndarray] = dict(data)
    for key in _MATRIX_KEYS:
        out[key] = np.ascontiguousarray(data[key], dtype=np.float32)
    for key in _COLUMN_KEYS:
        dtype = np.bool_ if key in FLAG_KEYS else np.float32
        out[key] = _arrays.vector(key, data[key], dtype)
    validate_dsrl(out, obs_dim=obs_dim, act_dim=act_dim)
    return out


def validate_dsrl(
    data: Mapping[str, Any], *, obs_dim: int | None = None, act_dim: int | None = None
) -> None:
    """Raise `InvalidDatasetError` unless `data` is a canonical DSRL dataset.

    Checks: the 7 keys, float32 values and bool flags, shapes [N, S] / [N, A] / [N] that agree,
    N > 0, finite values, and a terminal or timeout flag on the last row.
    """
    _check_keys_and_kinds(data)
    for key in FLOAT_KEYS:
        if data[key].dtype != np.float32:
            raise InvalidDatasetError(f"{key}: dtype {data[key].dtype}, expected float32")
    for key in FLAG_KEYS:
        if data[key].dtype != np.bool_:
            raise InvalidDatasetError(f"{key}: dtype {data[key].dtype}, expected bool")
    obs = data["observations"]
    if obs.ndim != 2 or obs.shape[0] == 0:
        raise InvalidDatasetError(f"observations: shape {obs.shape}, expected [N>0, obs_dim]")
    n = obs.shape[0]
    for key in _MATRIX_KEYS:
        arr = data[key]
        if arr.ndim != 2 or arr.shape[0] != n:
            raise InvalidDatasetError(f"{key}: shape {arr.shape}, expected [{n}, dim]")
    if data["next_observations"].shape != obs.shape:
        raise InvalidDatasetError(
            f"next_observations: shape {data['next_observations'].shape}, expected {obs.shape}"
        )
    for key in _COLUMN_KEYS:
        if data[key].shape != (n,):
            raise InvalidDatasetError(f"{key}: shape {data[key].shape}, expected ({n},)")
    if obs_dim is not None and obs.shape[1] != obs_dim:
        raise InvalidDatasetError(f"observations: dim {obs.shape[1]}, task expects {obs_dim}")
    if act_dim is not None and data["actions"].shape[1] != act_dim:
        raise InvalidDatasetError(
            f"actions: dim {data['actions'].shape[1]}, task expects {act_dim}"
        )
    for key in FLOAT_KEYS:
        _arrays.check_finite(key, data[key])
    if not (data["terminals"][-1] or data["timeouts"][-1]):
        done = np.flatnonzero(data["terminals"] | data["timeouts"])
        start = int(done[-1]) + 1 if done.size else 0
        raise InvalidDatasetError(
            f"terminals/timeouts: rows {start}..{n - 1} follow the last flag; set "
            "timeouts=True on the last row of a cut-off trajectory (or drop those rows)"
        )


DECLARED_LIMIT = 256 << 20  # bytes a dataset may declare before its storage is checked
EXPANSION_LIMIT = 1000  # declared / stored bytes beyond which a file is refused unread


def _check_declared_sizes(path: Path, datasets: dict[str, Any]) -> None:
    """Check what the file declares before reading any of it: the DSRL keys must agree on
    the number of rows, and no dataset may declare vastly more bytes than it stores (a
    3 KB file can declare 10^9 rows of fill value, and reading it would exhaust memory)."""
    rows = {k: datasets[k].shape[0] for k in DSRL_KEYS if k in datasets and datasets[k].shape}
    if len(set(rows.values())) > 1:
        raise InvalidDatasetError(f"{path}: the DSRL keys declare different row counts {rows}")
    for name, ds in datasets.items():
        declared = int(ds.size) * int(ds.dtype.itemsize)
        stored = int(ds.id.get_storage_size())
        if declared > DECLARED_LIMIT and declared > EXPANSION_LIMIT * max(stored, 1):
            raise InvalidDatasetError(
                f"{path}: {name} declares shape {ds.shape} ({declared} bytes) but stores "
                f"{stored} bytes; refusing to read it"
            )


def load_dsrl(
    path: str | os.PathLike[str], *, obs_dim: int | None = None, act_dim: int | None = None
) -> dict[str, np.ndarray]:
    """Read a DSRL HDF5 file (official or ours) into canonical numpy arrays, validated.

    Every dataset in the file is read, as DSRL does; extra keys come back unchanged.
    """
    p = Path(path)
    if not p.is_file():
        raise DatasetNotFoundError(errno.ENOENT, "no such dataset file", str(p))
    if not h5py.is_hdf5(p):
        raise InvalidDatasetError(f"{p}: not an HDF5 file")
    data: dict[str, Any] = {}
    try:
        with h5py.File(p, "r") as fh:
            names: list[str] = []
            fh.visititems(
                lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None
            )
            _check_declared_sizes(p, {name: fh[name] for name in names})
            for name in names:
                ds = fh[name]
                data[name] = ds[()] if ds.shape == () else ds[:]
    except OSError as err:
        raise InvalidDatasetError(f"{p}: unreadable HDF5 file ({err})") from err
    try:
        out = canonicalize_dsrl(data, obs_dim=obs_dim, act_dim=act_dim)
    except InvalidDatasetError as err:
        raise InvalidDatasetError(f"{p}: {err}") from None
    return out


def read_attrs(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The file's root attributes (provenance written by `save_dsrl`; DSRL ignores them)."""
    with h5py.File(path, "r") as fh:
        return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in fh.attrs.items()}


def readable_by_all(path: Path) -> None:
    """Give the file the mode a plain `open()` would (mkstemp makes it owner-only)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def hdf5_image(
    data: Mapping[str, Any],
    *,
    attrs: Mapping[str, str | int | float] | None = None,
    compression_level: int = 4,
) -> bytes:
    """The bytes of a DSRL HDF5 file holding `data`, built in memory.

    Building in memory keeps the HDF5 library away from the disk: on a full disk it reports
    write failures only at close (as RuntimeError, and can crash the interpreter at exit),
    whereas a plain byte write fails cleanly with ENOSPC.
    """
    name = f"cqdt-{uuid.uuid4().hex}.hdf5"
    with h5py.File(name, "w", driver="core", backing_store=False) as fh:
        for key, value in data.items():
            arr = np.asarray(value)
            if arr.ndim == 0:
                fh.create_dataset(key, data=arr)
                continue
            fh.create_dataset(
                key,
                data=arr,
                compression="gzip",
                compression_opts=compression_level,
                shuffle=True,
            )
        for key, value in (attrs or {}).items():
            fh.attrs[key] = value
        fh.flush()
        image: bytes = fh.id.get_file_image()
    return image


def _write_bytes(path: Path, image: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(image)


def save_dsrl(
    path: str | os.PathLike[str],
    data: Mapping[str, Any],
    *,
    attrs: Mapping[str, str | int | float] | None = None,
    compression_level: int = 4,
) -> Path:
    """Validate `data` and write it as a gzip-compressed DSRL file, atomically.

    The file appears under `path` only when complete; on any failure (full disk, unwritable
    folder) no file is left, an existing file is kept, and `DatasetWriteError` is raised.
    Extra numpy entries are written too; `attrs` become root attributes.
    """
    validate_dsrl(data)
    final = Path(path)
    image = hdf5_image(data, attrs=attrs, compression_level=compression_level)
    try:
        with atomic_path(final) as tmp:
            _write_bytes(tmp, image)
            readable_by_all(tmp)
    except OSError as err:
        raise DatasetWriteError(
            err.errno or errno.EIO, f"cannot write dataset {final}: {err}"
        ) from err
    return final


def dsrl_dataset_dirs() -> list[Path]:
    """Where DSRL keeps downloaded files: `$DSRL_DATASET_DIR`, then `~/.dsrl/datasets`."""
    dirs = []
    env = os.environ.get("DSRL_DATASET_DIR")
    if env:
        dirs.append(Path(env).expanduser())
    dirs.append(Path("~/.dsrl/datasets").expanduser())
    return dirs


def find_dsrl_file(task: Any) -> Path | None:
    """The released DSRL file for `task` if it was downloaded by hand, else None.

    Looks for the official name (e.g. `SafetyCarCircle-v0-100-1450.hdf5`) in each of
    `dsrl_dataset_dirs()`, then for any `SafetyCarCircle-v0-*.hdf5` there.
    """
    from cqdt.data.tasks import get_task

    spec = get_task(task)
    for folder in dsrl_dataset_dirs():
        if spec.dsrl_file and (folder / spec.dsrl_file).is_file():
            return folder / spec.dsrl_file
        matches = sorted(folder.glob(f"{spec.env_id}-*.hdf5")) if folder.is_dir() else []
        if matches:
            return matches[0]
    return None


def resolve_dataset(source: str | os.PathLike[str]) -> Path:
    """A dataset path from a file path or a task name (its downloaded DSRL file).

    Raises `DatasetNotFoundError` (a FileNotFoundError) saying where it looked and how to
    make a local dataset.
    """
    p = Path(source)
    if p.is_file():
        return p
    from cqdt.data.tasks import BULLET_TASKS, get_task

    name = str(source)
    spec = BULLET_TASKS.get(name) or next(
        (t for t in BULLET_TASKS.values() if name.lower() in (t.name.lower(), t.env_id.lower())),
        None,
    )
    if spec is None:
        raise DatasetNotFoundError(errno.ENOENT, "no such dataset file (nor a task name)", name)
    spec = get_task(spec.name)
    found = find_dsrl_file(spec)
    if found is not None:
        return found
    where = ", ".join(str(d) for d in dsrl_dataset_dirs())
    raise DatasetNotFoundError(
        errno.ENOENT,
        f"no DSRL file {spec.dsrl_file} for {spec.name} in {where}; download it there "
        f"or generate one with `cqdt collect --task {spec.name} --out FILE`",
        name,
    )


def shipped_dataset(name: str = "carcircle_small") -> Path:
    """Path of a dataset shipped inside the package (`cqdt/resources/<name>.hdf5`)."""
    path = Path(__file__).resolve().parent.parent / "resources" / f"{name}.hdf5"
    if not path.is_file():
        raise DatasetNotFoundError(errno.ENOENT, "no shipped dataset of that name", str(path))
    return path
