"""A versioned, deterministic container for named numpy arrays plus a JSON header.

An organ file is a zip archive holding ``header.json`` and one ``NAME.npy`` per array; the
layout, the versioning rule and the arrays the organ model stores are in ``docs/organ_file.md``.
The same header and arrays always give the same bytes, and a save either replaces the old file
completely or leaves it untouched.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import secrets
import struct
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, cast

import numpy as np

from metacut.errors import OrganFileError

FORMAT_NAME = "metacut-organ"
FORMAT_VERSION = 4

HEADER_MEMBER = "header.json"
NPY_SUFFIX = ".npy"
RESERVED_HEADER_KEYS = frozenset({"format", "format_version", "arrays"})
ARRAY_DTYPE_KINDS = "biufc"  # bool, signed and unsigned integers, floats, complex numbers

_ARRAY_NAME = re.compile(r"[A-Za-z0-9_]+")
_ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)  # the earliest date a zip entry can hold
_ZIP_UNIX_MODE = 0o100644 << 16  # regular file, rw-r--r--
_ZIP_CREATE_SYSTEM_UNIX = 3
_DEFLATE_LEVEL = 6
_NPY_VERSION = (1, 0)  # the oldest .npy layout: every numpy reads it
_TEMP_SUFFIX = ".tmp"
# What zipfile, zlib and numpy raise for a damaged archive or member; turned into OrganFileError.
_DAMAGED_FILE_ERRORS = (
    zipfile.BadZipFile,
    zlib.error,
    struct.error,
    EOFError,
    ValueError,
    NotImplementedError,
    RuntimeError,
)

JsonValue = None | bool | int | float | str | list["JsonValue"] | dict[str, "JsonValue"]


def write_organ_file(
    path: str | os.PathLike[str],
    header: Mapping[str, Any],
    arrays: Mapping[str, np.ndarray],
    *,
    compress: bool = False,
) -> None:
    """Save ``header`` and ``arrays`` to ``path`` atomically, with deterministic bytes.

    Args:
        path: destination file (conventionally ``*.organ``); its folder must exist.
        header: JSON-native values (dict with str keys, list, str, int, float, bool, None);
            numpy scalars are converted to Python numbers. The keys ``format``,
            ``format_version`` and ``arrays`` are reserved.
        arrays: name -> array; names use letters, digits and ``_``; dtypes are bool, integer,
            float or complex (any shape, stored C-ordered).
        compress: deflate the members. Off by default: stored members give the same bytes with
            any zlib build, and numpy reads them without inflating.

    Raises:
        OrganFileError: a header value or array is not storable, or the file cannot be written
            (the previous file at ``path``, if any, is then left unchanged).
    """
    path = Path(path)
    checked = {name: _storable_array(path, name, array) for name, array in arrays.items()}
    header_bytes = _header_bytes(path, header, checked)
    try:
        with open_atomic(path) as stream:
            _write_zip(stream, header_bytes, checked, compress=compress)
    except OSError as exc:
        raise OrganFileError(
            f"organ file {path}: cannot be written ({exc}); free disk space or choose another "
            "folder (any previous file there is unchanged)"
        ) from exc


def read_organ_file(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Load an organ file written by :func:`write_organ_file`.

    Returns:
        ``(header, arrays)``: the caller's header keys (without ``format``, ``format_version``
        and ``arrays``) and name -> C-ordered array with the dtype and shape that were saved.

    Raises:
        OrganFileError: the file is missing, not a zip, truncated, corrupt, of another format,
            or of a format version this metacut does not read.
    """
    path = Path(path)
    if not path.is_file():
        raise OrganFileError(f"organ file {path}: not found; check the path or build it again")
    try:
        with zipfile.ZipFile(path) as archive:
            header = _read_header(path, archive)
            table = _array_table(path, header)
            _check_members(path, archive, table)
            arrays = {name: _read_array(path, archive, name, spec) for name, spec in table.items()}
    except OrganFileError:
        raise
    except (OSError, *_DAMAGED_FILE_ERRORS) as exc:
        raise OrganFileError(
            f"organ file {path}: is not a readable zip archive, or is truncated or corrupt "
            f"({exc}); save or build it again"
        ) from exc
    return {k: v for k, v in header.items() if k not in RESERVED_HEADER_KEYS}, arrays


@contextmanager
def open_atomic(path: str | os.PathLike[str]) -> Iterator[IO[bytes]]:
    """Yield a binary stream whose content replaces ``path`` only if the block succeeds.

    The stream is a temporary file beside ``path``; on success it is flushed, fsynced and
    renamed over ``path`` (``os.replace``); on any exception it is deleted and ``path`` is
    left as it was. The new file gets the usual permissions (0o666 less the umask).
    """
    path = Path(path)
    temp = path.with_name(f".{path.name}.{secrets.token_hex(6)}{_TEMP_SUFFIX}")
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with open(fd, "wb") as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise


def _storable_array(path: Path, name: str, array: np.ndarray) -> np.ndarray:
    """``array`` as a C-ordered ndarray, or OrganFileError if it cannot be stored as ``name``."""
    if not isinstance(name, str) or not _ARRAY_NAME.fullmatch(name):
        raise OrganFileError(
            f"organ file {path}: array name {name!r} is not allowed; use letters, digits and '_'"
        )
    if not isinstance(array, np.ndarray):
        raise OrganFileError(
            f"organ file {path}: array {name!r} is a {type(array).__name__}, not a numpy array; "
            "pass np.asarray(value, dtype=...) with the dtype you mean"
        )
    if array.dtype.kind not in ARRAY_DTYPE_KINDS:
        raise OrganFileError(
            f"organ file {path}: array {name!r} has dtype {array.dtype}, which is not stored "
            "(object, string and structured arrays are refused); use a bool, integer, float or "
            "complex dtype"
        )
    return _c_ordered(array)


def _c_ordered(array: np.ndarray) -> np.ndarray:
    return array if array.flags.c_contiguous else array.copy(order="C")


def _header_bytes(path: Path, header: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> bytes:
    """``header.json`` content: the caller's keys, the format keys and the array table."""
    reserved = sorted(RESERVED_HEADER_KEYS.intersection(header))
    if reserved:
        raise OrganFileError(
            f"organ file {path}: header keys {reserved} are reserved for the container; rename them"
        )
    document = cast(dict[str, Any], _json_native(path, "header", dict(header)))
    document["format"] = FORMAT_NAME
    document["format_version"] = FORMAT_VERSION
    document["arrays"] = {
        name: {"dtype": array.dtype.str, "shape": list(array.shape)}
        for name, array in arrays.items()
    }
    text = json.dumps(document, sort_keys=True, indent=2, ensure_ascii=False, allow_nan=False)
    return (text + "\n").encode("utf-8")


def _json_native(path: Path, where: str, value: Any) -> JsonValue:
    """``value`` with numpy scalars turned into Python ones; OrganFileError if not JSON-native."""
    if isinstance(value, np.generic) and value.dtype.kind in "biufU":
        value = value.item()
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float) and math.isfinite(value):
        return value
    if isinstance(value, list):
        return [_json_native(path, f"{where}[{i}]", item) for i, item in enumerate(value)]
    if isinstance(value, dict) and all(isinstance(key, str) for key in value):
        return {key: _json_native(path, f"{where}.{key}", item) for key, item in value.items()}
    raise OrganFileError(
        f"organ file {path}: header value {where} = {value!r} ({type(value).__name__}) is not "
        "JSON-native; use None, bool, int, finite float, str, list or dict with str keys "
        "(store arrays in `arrays`, turn tuples into lists)"
    )


def _write_zip(
    stream: IO[bytes], header_bytes: bytes, arrays: Mapping[str, np.ndarray], *, compress: bool
) -> None:
    """Write the archive: ``header.json`` first, then the arrays sorted by name."""
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    level = _DEFLATE_LEVEL if compress else None
    with zipfile.ZipFile(stream, "w") as archive:
        archive.writestr(_zip_info(HEADER_MEMBER), header_bytes, method, level)
        for name in sorted(arrays):
            archive.writestr(_zip_info(name + NPY_SUFFIX), _npy_bytes(arrays[name]), method, level)


def _zip_info(member: str) -> zipfile.ZipInfo:
    """A ZipInfo with the fields that could vary between machines or runs pinned."""
    info = zipfile.ZipInfo(member, date_time=_ZIP_DATE_TIME)
    info.create_system = _ZIP_CREATE_SYSTEM_UNIX
    info.external_attr = _ZIP_UNIX_MODE
    return info


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, array, version=_NPY_VERSION, allow_pickle=False)
    return buffer.getvalue()


def _read_header(path: Path, archive: zipfile.ZipFile) -> dict[str, Any]:
    """The parsed ``header.json``, after checking the format name and version."""
    if HEADER_MEMBER not in archive.namelist():
        raise OrganFileError(
            f"organ file {path}: has no {HEADER_MEMBER} member, so it is not a metacut organ "
            "file or is incomplete; save or build it again"
        )
    try:
        header = json.loads(archive.read(HEADER_MEMBER).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise OrganFileError(
            f"organ file {path}: {HEADER_MEMBER} is not valid UTF-8 JSON ({exc}); save or build "
            "it again"
        ) from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        found = header.get("format") if isinstance(header, dict) else header
        raise OrganFileError(
            f"organ file {path}: format is {found!r}, not {FORMAT_NAME!r}; this is not a "
            "metacut organ file"
        )
    _check_version(path, header.get("format_version"))
    return header


def _check_version(path: Path, version: object) -> None:
    """Refuse a format version other than the supported ones (1 .. FORMAT_VERSION)."""
    is_int = isinstance(version, int) and not isinstance(version, bool)
    if is_int and version > FORMAT_VERSION:
        raise OrganFileError(
            f"organ file {path}: format_version {version} was written by a newer metacut (this "
            f"one reads up to {FORMAT_VERSION}); upgrade metacut"
        )
    if not is_int or version < 1:
        raise OrganFileError(
            f"organ file {path}: format_version {version!r} is not supported (expected an "
            f"integer from 1 to {FORMAT_VERSION}); save or build it again"
        )


def _array_table(path: Path, header: Mapping[str, Any]) -> dict[str, tuple[str, tuple[int, ...]]]:
    """The header's ``arrays`` table as name -> (dtype string, shape)."""
    table = header.get("arrays")
    if not isinstance(table, dict):
        raise _table_error(path, f"'arrays' is {table!r}, not a table")
    for name, spec in table.items():
        if not (_ARRAY_NAME.fullmatch(name) and _is_array_spec(spec)):
            raise _table_error(path, f"entry {name!r}: {spec!r} is not {{dtype, shape}}")
    return {name: (spec["dtype"], tuple(spec["shape"])) for name, spec in table.items()}


def _is_array_spec(spec: object) -> bool:
    """Whether ``spec`` is ``{"dtype": str, "shape": [non-negative ints]}``."""
    if not (isinstance(spec, dict) and spec.keys() == {"dtype", "shape"}):
        return False
    dtype, shape = spec["dtype"], spec["shape"]
    return (
        isinstance(dtype, str)
        and isinstance(shape, list)
        and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
    )


def _table_error(path: Path, defect: str) -> OrganFileError:
    return OrganFileError(
        f"organ file {path}: the arrays table in {HEADER_MEMBER} is malformed ({defect}); save or "
        "build it again"
    )


def _check_members(path: Path, archive: zipfile.ZipFile, table: Mapping[str, Any]) -> None:
    """Refuse members missing from, or not listed in, the array table."""
    present = set(archive.namelist()) - {HEADER_MEMBER}
    expected = {name + NPY_SUFFIX for name in table}
    missing, unlisted = sorted(expected - present), sorted(present - expected)
    if missing:
        raise OrganFileError(
            f"organ file {path}: array members {missing} listed in {HEADER_MEMBER} are missing; "
            "the file is incomplete, save or build it again"
        )
    if unlisted:
        raise OrganFileError(
            f"organ file {path}: members {unlisted} are not listed in {HEADER_MEMBER}; the file "
            "was altered, save or build it again"
        )


def _read_array(
    path: Path, archive: zipfile.ZipFile, name: str, spec: tuple[str, tuple[int, ...]]
) -> np.ndarray:
    """Member ``name`` as an array, checked against its (dtype, shape) entry in the header."""
    member = name + NPY_SUFFIX
    data = archive.read(member)  # checks the CRC-32
    try:
        array = np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
    except (*_DAMAGED_FILE_ERRORS, SyntaxError, TypeError) as exc:
        raise OrganFileError(
            f"organ file {path}: member {member} is not a valid .npy array ({exc}); save or "
            "build it again"
        ) from exc
    dtype, shape = spec
    if array.dtype.str != dtype or array.shape != shape:
        raise OrganFileError(
            f"organ file {path}: array {name!r} is {array.dtype.str} {array.shape} but "
            f"{HEADER_MEMBER} says {dtype} {shape}; the file is inconsistent, save or build it "
            "again"
        )
    return _c_ordered(array)
