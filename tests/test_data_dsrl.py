"""DSRL HDF5 io: byte-exact round trip, DSRL-compatible reading, every bad input rejected."""

from __future__ import annotations

import errno
import importlib.util
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from cqdt.data import dsrl
from cqdt.data.dsrl import DatasetWriteError, find_dsrl_file, load_dsrl, save_dsrl, validate_dsrl
from cqdt.errors import CQDTError, InvalidDatasetError


def make_data(lengths=(5, 3, 4), obs_dim=3, act_dim=2, seed=0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = sum(lengths)
    ends = np.cumsum(lengths) - 1
    terminals = np.zeros(n, dtype=bool)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[ends] = True
    terminals[ends[1]], timeouts[ends[1]] = True, False
    return {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "next_observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "costs": rng.integers(0, 2, size=n).astype(np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
    }


def test_round_trip_keeps_bytes_and_attrs(tmp_path: Path) -> None:
    data = make_data()
    path = save_dsrl(tmp_path / "d.hdf5", data, attrs={"task": "CarRun", "seed": 3})
    back = load_dsrl(path)
    assert sorted(back) == sorted(data)
    for key, value in data.items():
        assert back[key].dtype == value.dtype
        assert back[key].tobytes() == value.tobytes(), key
    assert dsrl.read_attrs(path) == {"task": "CarRun", "seed": 3}
    with h5py.File(path) as fh:  # the layout DSRL writes: root datasets, gzip
        assert all(fh[k].compression == "gzip" for k in dsrl.DSRL_KEYS)
    assert not [p for p in tmp_path.iterdir() if p.name != "d.hdf5"]  # no temp files left


def test_reads_what_dsrl_reader_tolerates(tmp_path: Path) -> None:
    """An official-style file: plain h5py gzip writes, float64 obs, (N, 1) columns, uint8 flags."""
    data = make_data()
    path = tmp_path / "SafetyCarRun-v0-40-3.hdf5"
    with h5py.File(path, "w") as fh:
        for key, value in data.items():
            if key == "observations":
                value = value.astype(np.float64)
            if key in ("rewards", "terminals"):
                value = value[:, None]
            if key in dsrl.FLAG_KEYS:
                value = value.astype(np.uint8)
            fh.create_dataset(key, data=value, compression="gzip")
        fh.create_dataset("extra/info", data=np.arange(3))
    back = load_dsrl(path)
    for key, value in data.items():
        assert back[key].dtype == value.dtype
        np.testing.assert_array_equal(back[key], value)
    np.testing.assert_array_equal(back["extra/info"], np.arange(3))


def _reader_like_dsrl(path: Path, obs_shape: tuple[int], act_shape: tuple[int]) -> dict:
    """The checks and casts of DSRL 0.1.0 `OfflineEnv.get_dataset(h5path=...)`, restated."""
    out = {}
    with h5py.File(path, "r") as fh:
        names: list[str] = []
        fh.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        for name in names:
            out[name] = fh[name][:]
    for key in dsrl.DSRL_KEYS:
        assert key in out
    n = out["observations"].shape[0]
    assert out["observations"].shape[1:] == obs_shape
    assert out["actions"].shape[1:] == act_shape
    for key in ("rewards", "costs", "terminals"):
        assert out[key].shape == (n,)
    done = np.where((out["terminals"] == 1) | (out["timeouts"] == 1))[0]
    assert done[-1] == n - 1  # nothing silently dropped by its trajectory split
    return out


def test_our_file_meets_dsrl_reader(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = make_data(obs_dim=7, act_dim=2)
    path = save_dsrl(tmp_path / "ours.hdf5", data)
    got = _reader_like_dsrl(path, (7,), (2,))
    for key in data:
        assert got[key].tobytes() == data[key].tobytes()
    if importlib.util.find_spec("dsrl") is None:
        pytest.skip("dsrl not installed (pip install --no-deps dsrl); restated checks passed")
    monkeypatch.setenv("DSRL_DATASET_DIR", str(tmp_path / "dsrl_home"))
    monkeypatch.setenv("DSRL_SUPPRESS_IMPORT_ERROR", "1")
    import gymnasium as gym

    from cqdt.data.envs import real_std_streams

    with real_std_streams():
        import dsrl as dsrl_pkg  # noqa: F401  (registers Offline*-v0)

        env = gym.make("OfflineCarRun-v0")
    loaded = env.unwrapped.get_dataset(h5path=str(path))
    for key in data:
        assert loaded[key].dtype == data[key].dtype
        assert loaded[key].tobytes() == data[key].tobytes(), key
    env.close()


def _bad(**changes):
    data = make_data()
    for key, value in changes.items():
        if value is None:
            del data[key]
        else:
            data[key] = value(data[key]) if callable(value) else value
    return data


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (_bad(costs=None), "missing key"),
        (_bad(rewards=lambda v: v.astype(np.int32)), "rewards: dtype int32"),
        (_bad(terminals=lambda v: v.astype(np.float32)), "terminals: dtype float32, expected bool"),
        (
            _bad(
                observations=lambda v: np.where(np.arange(12)[:, None] == 4, np.nan, v).astype(
                    np.float32
                )
            ),
            "observations: non-finite value (NaN or inf) at row 4",
        ),
        (
            _bad(costs=lambda v: np.where(np.arange(12) == 7, np.inf, v).astype(np.float32)),
            "costs: non-finite value (NaN or inf) at row 7",
        ),
        (_bad(actions=lambda v: v[:-1]), "actions: shape (11, 2)"),
        (_bad(next_observations=lambda v: v[:, :2]), "next_observations: shape (12, 2)"),
        (_bad(rewards=lambda v: v[:-2]), "rewards: shape (10,)"),
        (_bad(timeouts=lambda v: np.r_[v[:-1], False]), "rows 8..11 follow the last flag"),
        (_bad(observations=lambda v: v.reshape(-1)), "observations: shape (36,)"),
        (_bad(rewards=[1.0] * 12), "rewards: expected a numpy array"),
    ],
)
def test_validation_names_the_problem(data, message, tmp_path: Path) -> None:
    with pytest.raises(InvalidDatasetError, match=re.escape(message)):
        validate_dsrl(data)
    with pytest.raises(InvalidDatasetError):
        save_dsrl(tmp_path / "bad.hdf5", data)
    assert list(tmp_path.iterdir()) == []  # nothing written for invalid data


def test_dims_checked_against_task() -> None:
    with pytest.raises(InvalidDatasetError, match="observations: dim 3, task expects 8"):
        validate_dsrl(make_data(), obs_dim=8)
    with pytest.raises(InvalidDatasetError, match="actions: dim 2, task expects 4"):
        validate_dsrl(make_data(), act_dim=4)


def _write_raw(path: Path, data: dict) -> None:
    with h5py.File(path, "w") as fh:
        for key, value in data.items():
            fh.create_dataset(key, data=value)


def test_load_rejects_bad_files(tmp_path: Path) -> None:
    text = tmp_path / "notes.hdf5"
    text.write_text("not hdf5 at all")
    with pytest.raises(InvalidDatasetError, match="not an HDF5 file"):
        load_dsrl(text)
    with pytest.raises(FileNotFoundError):
        load_dsrl(tmp_path / "missing.hdf5")
    data = make_data()
    del data["timeouts"]
    _write_raw(tmp_path / "nokey.hdf5", data)
    with pytest.raises(InvalidDatasetError, match="nokey.hdf5: dataset is missing key.*timeouts"):
        load_dsrl(tmp_path / "nokey.hdf5")
    data = make_data()
    data["terminals"] = data["terminals"].astype(np.uint8) * 2
    _write_raw(tmp_path / "flags.hdf5", data)
    with pytest.raises(
        InvalidDatasetError, match="flags.hdf5: terminals: flag 2 at index 7 is not 0 or 1"
    ):
        load_dsrl(tmp_path / "flags.hdf5")
    data = make_data()
    data["rewards"] = np.array(["a"] * 12, dtype="S1")
    _write_raw(tmp_path / "str.hdf5", data)
    with pytest.raises(InvalidDatasetError, match="rewards: dtype"):
        load_dsrl(tmp_path / "str.hdf5")


def test_write_into_unwritable_folder(tmp_path: Path) -> None:
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    with pytest.raises(DatasetWriteError, match="cannot write dataset"):
        save_dsrl(blocker / "sub" / "d.hdf5", make_data())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def _disk_fills_halfway(path: Path, image: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(image[: len(image) // 2])
    raise OSError(errno.ENOSPC, "No space left on device")


def test_full_disk_leaves_no_partial_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dsrl, "_write_bytes", _disk_fills_halfway)
    target = tmp_path / "d.hdf5"
    with pytest.raises(DatasetWriteError) as info:
        save_dsrl(target, make_data())
    assert info.value.errno == errno.ENOSPC
    assert isinstance(info.value, CQDTError) and isinstance(info.value, OSError)
    assert list(tmp_path.iterdir()) == []


def test_existing_file_survives_failed_overwrite(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = save_dsrl(tmp_path / "d.hdf5", make_data(seed=1))
    before = target.read_bytes()
    monkeypatch.setattr(dsrl, "_write_bytes", _disk_fills_halfway)
    with pytest.raises(DatasetWriteError):
        save_dsrl(target, make_data(seed=2))
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["d.hdf5"]


def test_find_official_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DSRL_DATASET_DIR", str(tmp_path))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert find_dsrl_file("CarRun") is None
    official = save_dsrl(tmp_path / "SafetyCarRun-v0-40-651.hdf5", make_data())
    assert find_dsrl_file("carrun") == official
    assert dsrl.resolve_dataset("CarRun") == official
    assert dsrl.resolve_dataset(official) == official
    with pytest.raises(FileNotFoundError, match="cqdt collect --task AntRun"):
        dsrl.resolve_dataset("AntRun")
    with pytest.raises(FileNotFoundError, match="nor a task name"):
        dsrl.resolve_dataset(tmp_path / "nothing.hdf5")


def test_a_tiny_file_declaring_a_billion_rows_is_refused_unread(tmp_path: Path) -> None:
    import h5py

    path = tmp_path / "huge.hdf5"
    n = 10**9
    with h5py.File(path, "w") as fh:  # chunked, never written: only fill value on disk
        for key, shape, dtype in (
            ("observations", (n, 8), "f4"),
            ("next_observations", (n, 8), "f4"),
            ("actions", (n, 2), "f4"),
            ("rewards", (n,), "f4"),
            ("costs", (n,), "f4"),
            ("terminals", (n,), "?"),
            ("timeouts", (n,), "?"),
        ):
            fh.create_dataset(key, shape=shape, dtype=dtype, chunks=True)
    assert path.stat().st_size < 100_000
    with pytest.raises(dsrl.InvalidDatasetError, match="declares shape .* refusing to read"):
        dsrl.load_dsrl(path)


def test_keys_declaring_different_row_counts_are_refused_unread(tmp_path: Path) -> None:
    import h5py

    path = tmp_path / "ragged.hdf5"
    with h5py.File(path, "w") as fh:
        fh.create_dataset("rewards", data=np.zeros(5, np.float32))
        fh.create_dataset("costs", data=np.zeros(7, np.float32))
    with pytest.raises(dsrl.InvalidDatasetError, match="different row counts"):
        dsrl.load_dsrl(path)
