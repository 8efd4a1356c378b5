"""Atomic writes and safe reads of the pipeline's files.

A stage that is killed part way must leave no half-written file: every writer here writes to a
temporary file in the same directory and renames it into place (``os.replace`` is atomic on
POSIX). Readers never unpickle: ``.npy``/``.npz`` load with ``allow_pickle=False``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from stablegrasp.errors import InputError

# mkstemp creates files 0600; outputs get the ordinary mode the user's umask gives.
_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix or ".tmp",
                               dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; on success it replaces ``path`` whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def save_npy(path: str | Path, array: np.ndarray) -> None:
    """Write one array as ``.npy``, atomically."""
    with atomic_path(path, ".npy") as tmp:
        np.save(tmp, np.ascontiguousarray(array), allow_pickle=False)


def save_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """Write named arrays as an uncompressed ``.npz``, atomically."""
    with atomic_path(path, ".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()})


def save_json(path: str | Path, obj: Any) -> None:
    """Write JSON (sorted keys, two-space indent, trailing newline), atomically."""
    text = json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n"
    with atomic_path(path, ".json") as tmp:
        tmp.write_text(text, encoding="utf-8")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def regular_file(path: str | Path) -> int:
    """The size in bytes of the regular file at ``path``; an :class:`InputError` if there is
    none, or it is a folder, a device or a pipe (reading ``/dev/zero`` never ends, a pipe may
    never answer)."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        what = "a folder" if stat.S_ISDIR(info.st_mode) else "a device, a pipe or a socket"
        raise InputError(path, f"not a regular file ({what})")
    return info.st_size


def load_json(path: str | Path) -> Any:
    """Read JSON; a missing or malformed file is an :class:`InputError`."""
    regular_file(path)
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror}") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, an integer of 4 300 digits
        raise InputError(path, f"not valid JSON ({str(exc).split('; ')[0]})") from None
    except RecursionError:
        raise InputError(path, "not valid JSON here (nested too deeply)") from None


#: The first bytes of a ``.npy`` file.
NPY_MAGIC = b"\x93NUMPY"


def _npy_header(fh, path: str | Path, size: int) -> None:
    """Check the ``.npy`` header at ``fh`` (at its start) against the file's ``size``: a header
    promising more bytes than the file holds (a truncated file, or a forged shape that would ask
    for petabytes) or fewer (more after the array, which NumPy would ignore: two arrays saved
    into one file, or junk) is an :class:`InputError`; ``fh`` is left at the start."""
    version = np.lib.format.read_magic(fh)
    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                   else np.lib.format.read_array_header_2_0)
    shape, _, dtype = read_header(fh)
    if dtype.hasobject:
        raise InputError(path, "holds Python objects (a pickle); only numeric arrays are accepted")
    promised = fh.tell() + int(np.prod(shape, dtype=object)) * dtype.itemsize
    if promised > size:
        raise InputError(path, f"truncated .npy file: its header promises {promised} bytes "
                               f"(shape {shape}), the file holds {size}")
    if promised < size:
        raise InputError(path, f"{size - promised} bytes follow its array of shape {shape} "
                               "(two arrays saved into one file, or junk), which NumPy would ignore")
    fh.seek(0)


def load_npy(path: str | Path) -> np.ndarray:
    """Read a ``.npy`` without ever unpickling; any failure is an :class:`InputError`."""
    size = regular_file(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(NPY_MAGIC))
            if not head:
                raise InputError(path, "the file is empty")
            if head != NPY_MAGIC:  # else NumPy would take it for a pickle
                raise InputError(path, "not a NumPy .npy file (no .npy header; text or another "
                                       "format?)")
            fh.seek(0)
            _npy_header(fh, path, size)
            return np.load(fh, allow_pickle=False)
    except InputError:
        raise
    except EOFError:
        raise InputError(path, "empty or truncated .npy file") from None
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:  # object arrays, refused by their header, never get here
        raise InputError(path, f"not a numeric .npy array: {' '.join(str(exc).split())}") from None


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Read every array of a ``.npz`` without unpickling; failure is an :class:`InputError`."""
    regular_file(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except EOFError:
        raise InputError(path, "empty or truncated .npz file") from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a readable .npz of numeric arrays: {exc}") from None
