"""Atomic file writes: nothing half-written is ever left under the final name."""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is fsynced and renamed over `path`.

    On any exception the temporary file is removed and `path` is left as it was.
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    # mkstemp creates 0600; give the final file the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, final)
    except BaseException as err:
        # Writers report a full disk in their own words (torch: "file write failed"); say it.
        # Measured before the partial file is deleted, which would give its space back.
        full = isinstance(err, Exception) and (
            _is_enospc(err) or free_bytes(final.parent) < FULL_DISK_BYTES
        )
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if full:
            raise OSError(errno.ENOSPC, "No space left on device (disk full)", str(final)) from err
        raise


def _is_enospc(err: BaseException | None) -> bool:
    while err is not None:
        if isinstance(err, OSError) and err.errno == errno.ENOSPC:
            return True
        err = err.__cause__ or err.__context__
    return False


FULL_DISK_BYTES = 1 << 20  # under 1 MiB free, a failed write is taken to be a full disk


def free_bytes(folder: Path) -> int:
    """Bytes available to this user on `folder`'s file system."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return 1 << 62
    return st.f_bavail * st.f_frsize


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write `text` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


LOCK_FILE = ".cqdt.lock"


@contextlib.contextmanager
def file_lock(lock_file: str | Path, what: str) -> Iterator[None]:
    """Hold an advisory lock (fcntl) on `lock_file` while a run writes `what`.

    A second writer is refused at once with a ConfigError naming the holder's PID, instead
    of two runs interleaving their checkpoints and metrics. The lock dies with its process
    (kill -9 included), so a stale lock never blocks a resume.
    """
    import fcntl

    from cqdt.errors import ConfigError

    path = Path(lock_file)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise ConfigError(
                f"{what} is in use by another cqdt process (PID {holder}); wait for it to "
                "finish or write to another folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


@contextlib.contextmanager
def folder_lock(folder: str | Path) -> Iterator[Path]:
    """`file_lock` on an output folder; once held, orphan temp files of killed writes go."""
    path = Path(folder)
    with file_lock(path / LOCK_FILE, str(path)):
        remove_orphan_temps(path)
        yield path


def remove_orphan_temps(folder: Path, name: str = "*") -> list[Path]:
    """Delete the temporary files `atomic_path` leaves when its process is killed mid-write
    (of files matching `name` in `folder`).

    Only safe while holding the lock that covers them (no live writer can own one).
    """
    removed = []
    for tmp in folder.glob(f".{name}.*.tmp"):
        if tmp.is_file():
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
                removed.append(tmp)
    return removed
