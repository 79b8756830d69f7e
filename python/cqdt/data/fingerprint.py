"""A content hash of a dataset: the key under which derived artefacts (critics, variants) are
cached and by which a resume recognises its data, whatever the file is called."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping

import numpy as np


def content_hash(arrays: Mapping[str, np.ndarray]) -> str:
    """BLAKE2b (128 bit, hex) over every array's name, dtype, shape and bytes, in key order.

    All rows count (a change in the middle of a file changes the hash); it reads memory at
    about 1 GB/s, a fraction of a second for a full-size bullet dataset.
    """
    digest = hashlib.blake2b(digest_size=16)
    for key in sorted(arrays):
        value = np.ascontiguousarray(arrays[key])
        digest.update(f"{key}|{value.dtype.str}|{value.shape}|".encode())
        digest.update(value.view(np.uint8).data if value.size else b"")
    return digest.hexdigest()
