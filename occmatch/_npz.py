"""Reading ``.npy`` and ``.npz`` files with every array header checked first.

:func:`open_arrays` opens a regular file (never a FIFO, device or directory, which
could block or never end), tells an ``.npz`` (a zip archive) from an ``.npy`` by
its leading bytes, and reads the header of each array it is asked for with
:func:`numpy.lib.format.read_magic` and ``read_array_header_1_0`` / ``_2_0``: its
shape and dtype, before any array data is read or decompressed. The size an
array declares is checked against the bytes that hold it (the file, or a stored
zip member) and, for compressed members, against a cap on the bytes they may
declare together, so a small file cannot ask for an arbitrary allocation. The
callers (:mod:`occmatch.io`, :mod:`occmatch_train.demos`) check the shapes
against each other from :attr:`Arrays.headers` before they call
:meth:`Arrays.read`.
"""

from __future__ import annotations

import lzma
import math
import os
import stat
import struct
import zipfile
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.lib import format as npformat

__all__ = ["DEFAULT_MAX_BYTES", "ArchiveError", "ArrayHeader", "Arrays", "open_arrays"]

#: The bytes that the compressed members of one ``.npz`` may declare together (1 GiB).
DEFAULT_MAX_BYTES = 2**30

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_MAGIC = b"\x93NUMPY"

# What a corrupt archive or array can raise from zipfile, its decompressors and numpy.
_READ_ERRORS = (
    zipfile.BadZipFile,
    zipfile.LargeZipFile,
    OSError,
    EOFError,
    ValueError,
    TypeError,
    RuntimeError,  # an encrypted member
    NotImplementedError,  # an unsupported compression method
    zlib.error,
    lzma.LZMAError,
    struct.error,
    SyntaxError,
    MemoryError,  # a header nested too deeply to parse
)


class ArchiveError(ValueError):
    """A file that is not a readable ``.npy`` / ``.npz``, or one of its arrays.

    Attributes
    ----------
    field : str or None
        The array (the member's name less ``.npy``) the problem is in, or None when
        it is the file's.
    reason : str
        The problem, without the file's name (callers add it).
    """

    def __init__(self, reason: str, field: str | None = None):
        super().__init__(reason if field is None else f"field {field!r}: {reason}")
        self.field = field
        self.reason = reason


@dataclass(frozen=True)
class ArrayHeader:
    """What an array's ``.npy`` header declares.

    Attributes
    ----------
    shape : tuple of int
    dtype : numpy.dtype
    nbytes : int
        ``prod(shape) * dtype.itemsize``: the bytes its data takes once read.
    compressed : bool
        Whether it is a compressed zip member (its size is then bounded by the cap
        rather than by the file's size).
    """

    shape: tuple
    dtype: np.dtype
    nbytes: int
    compressed: bool

    def describe(self) -> str:
        """The declared shape, dtype and size in words.

        Returns
        -------
        str
            For example ``"shape (1000, 7) float64 (56000 bytes)"``.
        """
        return f"shape {self.shape} {self.dtype} ({self.nbytes} bytes)"


def _header(fp: Any, field: str | None, compressed: bool) -> tuple[ArrayHeader, int]:
    """The header at ``fp``'s position and the bytes it took, or an ArchiveError."""
    start = fp.tell()
    try:
        version = npformat.read_magic(fp)
        if version == (1, 0):
            shape, _, dtype = npformat.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, _, dtype = npformat.read_array_header_2_0(fp)
        else:
            raise ArchiveError(
                f"is in .npy format version {version[0]}.{version[1]}, which is not read "
                "(versions 1.0 and 2.0 are)",
                field,
            )
        used = fp.tell() - start
    except ArchiveError:
        raise
    except (*_READ_ERRORS, RecursionError) as exc:
        raise ArchiveError(f"has an unreadable .npy header ({exc})", field) from None
    if any(n < 0 for n in shape):
        raise ArchiveError(f"declares a negative dimension in shape {shape}", field)
    if dtype.hasobject:
        raise ArchiveError(
            f"holds Python objects (dtype {dtype}); only numeric arrays are read", field
        )
    nbytes = math.prod(shape) * dtype.itemsize
    return ArrayHeader(tuple(shape), dtype, nbytes, compressed), used


class Arrays:
    """The arrays of an opened ``.npy`` or ``.npz`` file, headers checked.

    Made by :func:`open_arrays`; a context manager that closes the file.

    Attributes
    ----------
    is_npy : bool
        Whether the file is a single ``.npy`` array (its one name is ``"array"``).
    names : list of str
        The arrays of the file: the ``.npz`` members whose names end in ``.npy``,
        less that suffix, in the archive's order; ``["array"]`` for an ``.npy``.
    headers : dict of str to ArrayHeader
        The checked headers (:meth:`check`): the arrays that :meth:`read` reads.
    """

    def __init__(
        self, fp: Any, size: int, zf: zipfile.ZipFile | None, max_bytes: int, raise_with: str
    ):
        self._fp = fp
        self._size = size
        self._zip = zf
        self._max_bytes = max_bytes
        self._raise_with = raise_with
        self._compressed_total = 0
        self._members: dict[str, zipfile.ZipInfo] = {}
        self.is_npy = zf is None
        self.names: list[str] = []
        self.headers: dict[str, ArrayHeader] = {}

    def check(self, names: Any) -> None:
        """Read and check the headers of some arrays, before any of their data.

        An array declaring more bytes than hold it (the ``.npy`` file, or its stored
        zip member) is refused, and so is a compressed member that takes the bytes
        declared by the compressed members checked so far past ``max_bytes``.

        Parameters
        ----------
        names : iterable of str
            Arrays of :attr:`names`; others are ignored.

        Returns
        -------
        None
            The headers are added to :attr:`headers`.

        Raises
        ------
        ArchiveError
            A corrupt or unsupported header, an object array, a negative
            dimension, or a declared size past what holds it or past the cap;
            the message names the array.
        """
        for name in names:
            if name not in self.names or name in self.headers:
                continue
            if self._zip is None:
                self._fp.seek(0)
                header, used = _header(self._fp, None, False)
                if header.nbytes > self._size - used:
                    raise ArchiveError(
                        f"declares {header.describe()}, but the file holds only "
                        f"{self._size - used} bytes of array data"
                    )
                self.headers[name] = header
                continue
            info = self._members[name]
            if info.header_offset + info.compress_size > self._size:
                raise ArchiveError(
                    f"is truncated: its member needs {info.compress_size} bytes at offset "
                    f"{info.header_offset} of a {self._size}-byte file",
                    name,
                )
            compressed = info.compress_type != zipfile.ZIP_STORED
            try:
                with self._zip.open(info) as member:
                    header, used = _header(member, name, compressed)
            except ArchiveError:
                raise
            except _READ_ERRORS as exc:
                raise ArchiveError(f"is unreadable ({exc})", name) from None
            if not compressed and header.nbytes > info.compress_size - used:
                raise ArchiveError(
                    f"declares {header.describe()}, but its stored member holds only "
                    f"{max(info.compress_size - used, 0)} bytes of array data",
                    name,
                )
            if compressed:
                self._compressed_total += header.nbytes
                if self._compressed_total > self._max_bytes:
                    raise ArchiveError(
                        f"declares {header.describe()} once decompressed; the compressed "
                        f"arrays read from this file would take {self._compressed_total} "
                        f"bytes, more than the limit of {self._max_bytes} (raise it with "
                        f"{self._raise_with})",
                        name,
                    )
            self.headers[name] = header

    def read(self, name: str) -> np.ndarray:
        """Read one array whose header was checked.

        Parameters
        ----------
        name : str
            A key of :attr:`headers`.

        Returns
        -------
        numpy.ndarray
            The array, of the shape and dtype its header declares.

        Raises
        ------
        KeyError
            If ``name`` is not a key of :attr:`headers`.
        ArchiveError
            If the data is truncated or corrupt.
        """
        if name not in self.headers:
            raise KeyError(f"array {name!r} was not checked (checked: {sorted(self.headers)})")
        try:
            if self._zip is None:
                self._fp.seek(0)
                return npformat.read_array(self._fp, allow_pickle=False)
            with self._zip.open(self._members[name]) as member:
                return npformat.read_array(member, allow_pickle=False)
        except _READ_ERRORS as exc:
            field = None if self.is_npy else name
            raise ArchiveError(f"is truncated or corrupt ({exc})", field) from None

    def close(self) -> None:
        """Close the file.

        Returns
        -------
        None
        """
        if self._zip is not None:
            self._zip.close()
        self._fp.close()

    def __enter__(self) -> Arrays:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _open_regular(path: Any) -> tuple[Any, int]:
    """A binary file object on a regular file and its size, or an ArchiveError.

    The file is opened without blocking (a FIFO would otherwise wait for a writer)
    and its type is taken from the opened descriptor, so what is checked is what
    is read.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise ArchiveError("does not exist") from None
    except OSError as exc:
        raise ArchiveError(f"cannot be opened ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file"
            raise ArchiveError(f"is {kind}; only regular .npz or .npy files are read")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb"), st.st_size
    except BaseException:
        os.close(fd)
        raise


def open_arrays(
    path: Any,
    names: Any = None,
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
    raise_with: str = "max_bytes",
) -> Arrays:
    """Open an ``.npy`` or ``.npz`` file and check the headers of its arrays.

    Parameters
    ----------
    path : str or path-like
    names : iterable of str, optional
        The arrays whose headers are checked now (see :meth:`Arrays.check`).
        Default: all of them.
    max_bytes : int
        The most bytes the compressed members checked may declare together.
        Stored (uncompressed) members and ``.npy`` files are bounded by the
        bytes that hold them instead.
    raise_with : str
        How the caller raises ``max_bytes`` (an argument's or option's name), for
        the message.

    Returns
    -------
    Arrays
        Open; close it (or use it as a context manager).

    Raises
    ------
    ArchiveError
        A missing file, one that is not a regular file, not an ``.npz`` or
        ``.npy`` archive, a corrupt archive, or a bad header of an array in
        ``names`` (see :meth:`Arrays.check`).
    TypeError, ValueError
        If ``max_bytes`` is not a positive integer.
    """
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, (int, np.integer)):
        raise TypeError(f"max_bytes must be an integer, got {type(max_bytes).__name__}")
    if max_bytes <= 0:
        raise ValueError(f"max_bytes must be positive, got {max_bytes}")
    fp, size = _open_regular(path)
    try:
        head = fp.read(6)
        if head.startswith(_NPY_MAGIC):
            arrays = Arrays(fp, size, None, int(max_bytes), raise_with)
            arrays.names = ["array"]
        elif head.startswith(_ZIP_MAGIC):
            fp.seek(0)
            try:
                zf = zipfile.ZipFile(fp)
                infos = zf.infolist()
            except _READ_ERRORS as exc:
                raise ArchiveError(f"is not a readable .npz archive ({exc})") from None
            arrays = Arrays(fp, size, zf, int(max_bytes), raise_with)
            for info in infos:
                if info.filename.endswith(".npy") and not info.is_dir():
                    name = info.filename[: -len(".npy")]
                    if name not in arrays._members:
                        arrays.names.append(name)
                    arrays._members[name] = info  # of a repeated name, the last (as zipfile)
        else:
            start = "it is empty" if not head else f"it starts with {head!r}"
            raise ArchiveError(f"is not an .npz or .npy archive ({start})")
    except BaseException:
        fp.close()
        raise
    try:
        arrays.check(arrays.names if names is None else names)
    except BaseException:
        arrays.close()
        raise
    return arrays
