"""Hand-made ``.npy`` / ``.npz`` files whose headers declare what their data does not hold.

Shared by the tests of :mod:`occmatch._npz`, :mod:`occmatch.io` and
:mod:`occmatch_train.demos`; import them as ``from tests.npz_files import ...``.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np

__all__ = ["npy_bytes", "write_zeros_member", "write_zip"]


def npy_bytes(shape, dtype=np.float64, data: bytes = b"", version=(1, 0)) -> bytes:
    """An ``.npy`` header declaring ``shape`` and ``dtype``, followed by ``data``."""
    buf = io.BytesIO()
    header = {
        "descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
        "fortran_order": False,
        "shape": tuple(shape),
    }
    if version == (1, 0):
        np.lib.format.write_array_header_1_0(buf, header)
    else:
        np.lib.format.write_array_header_2_0(buf, header)
    return buf.getvalue() + data


def write_zip(path, members: dict, compression=zipfile.ZIP_STORED):
    """A zip archive of ``name -> bytes`` members (``.npy`` appended to the names)."""
    with zipfile.ZipFile(path, "w", compression=compression) as zf:
        for name, data in members.items():
            zf.writestr(f"{name}.npy", data)
    return path


def write_zeros_member(path, name, shape, chunk=1 << 20):
    """A deflated ``.npz`` of one float64 zero array, written without allocating it."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
            f.write(npy_bytes(shape))
            left = int(np.prod(shape)) * 8
            zeros = bytes(chunk)
            while left > 0:
                f.write(zeros[: min(chunk, left)])
                left -= chunk
    return path
