"""Reading the licensed SMPL-X (``.npz`` / ``.pkl``) and MANO (``.pkl``) model files as plain arrays.

The official pickles were written by Python 2 with ``chumpy`` objects (``chumpy.ch.Ch``) for some
arrays and ``scipy.sparse`` matrices for the joint regressor. :func:`read_model_file` reads them
without importing either package: :class:`_ModelUnpickler` is an allow-list unpickler that

* maps every ``chumpy.*`` class to a stand-in that keeps the pickled state; a plain ``Ch`` holds
  its value in ``state["x"]`` (chumpy's ``__getstate__`` is the instance ``__dict__``), which
  becomes the array. A chumpy *expression* (another chumpy class, no ``x``) is an error naming the
  key: it cannot be evaluated without chumpy;
* maps every ``scipy.sparse.*`` matrix class (old ``scipy.sparse.csc`` or new
  ``scipy.sparse._csc`` paths) to a stand-in that rebuilds the dense array from ``data``,
  ``indices``, ``indptr`` (CSC / CSR) or ``row``, ``col`` (COO) and ``_shape``;
* lets numpy's own reconstructors through (``numpy.core.multiarray._reconstruct``, dtypes,
  scalars, both the ``numpy.core`` and ``numpy._core`` spellings) and a few builtins;
* refuses anything else (a pickle can run arbitrary code), naming the module and class.

``.npz`` files are read with ``allow_pickle=False``; only the keys asked for are decoded (the real
SMPL-X npz carries pickled ``joint2num`` / ``part2num`` dictionaries that are never needed).
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["ModelFileError", "read_model_file", "dense_array", "check_shape"]


class ModelFileError(ValueError):
    """A model file is missing, unreadable, or lacks a key / has a key of the wrong shape."""


class _ChumpyObject:
    """Stand-in for any ``chumpy`` class: keeps the pickled state (``x`` holds a plain Ch's value)."""

    _chumpy_class = "chumpy.ch.Ch"

    def __new__(cls, *args, **kwargs):
        return object.__new__(cls)

    def __init__(self, *args, **kwargs):  # chumpy objects are rebuilt by NEWOBJ/REDUCE + BUILD
        pass

    def __setstate__(self, state):
        self.__dict__["_state"] = state if isinstance(state, dict) else {"_raw": state}


class _SparseMatrix:
    """Stand-in for a ``scipy.sparse`` matrix: keeps the pickled state, densified by :func:`dense_array`."""

    _sparse_class = "scipy.sparse.csc_matrix"

    def __new__(cls, *args, **kwargs):
        return object.__new__(cls)

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        self.__dict__["_state"] = state if isinstance(state, dict) else {"_raw": state}


def _make_stub(base: type, attr: str, qualname: str) -> type:
    return type(base.__name__, (base,), {attr: qualname})


_NUMPY_OK = {
    "_reconstruct", "scalar", "_frombuffer", "ndarray", "dtype", "matrix", "_ndarray_reconstruct",
}  # fmt: skip
_NUMPY2 = int(np.__version__.split(".")[0]) >= 2
_BUILTINS_OK = {"object", "set", "frozenset", "list", "dict", "tuple", "complex", "bytearray", "slice", "range"}


class _ModelUnpickler(pickle.Unpickler):
    """Allow-list unpickler for body-model pickles (see the module docstring)."""

    def __init__(self, file, source: str):
        super().__init__(file, encoding="latin1")
        self.source = source

    def find_class(self, module: str, name: str):  # noqa: D401 - pickle API
        root = module.split(".")[0]
        if root == "chumpy":
            return _make_stub(_ChumpyObject, "_chumpy_class", f"{module}.{name}")
        if module.startswith("scipy.sparse"):
            if name.endswith(("_matrix", "_array")):
                return _make_stub(_SparseMatrix, "_sparse_class", f"{module}.{name}")
        if root == "numpy" and name in _NUMPY_OK:
            # numpy.core (numpy 1.x, the Python 2 pickles) was renamed numpy._core in numpy 2
            if module.startswith("numpy.core") and _NUMPY2:
                module = "numpy._core" + module[len("numpy.core"):]
            elif module.startswith("numpy._core") and not _NUMPY2:
                module = "numpy.core" + module[len("numpy._core"):]
            return super().find_class(module, name)
        if module in ("copy_reg", "copyreg") and name == "_reconstructor":
            return super().find_class("copyreg", name)
        if module in ("__builtin__", "builtins") and name in _BUILTINS_OK:
            return super().find_class("builtins", name)
        if module == "_codecs" and name == "encode":
            return super().find_class(module, name)
        if module == "collections" and name == "OrderedDict":
            return super().find_class(module, name)
        raise ModelFileError(
            f"{self.source}: refusing to unpickle {module}.{name} (only numpy arrays, scipy.sparse matrices, "
            "chumpy arrays and plain containers are expected in a body-model file)"
        )


def dense_array(value: Any, key: str, source: str) -> np.ndarray:
    """A plain numpy array from a decoded value (ndarray, chumpy stand-in, sparse stand-in, list)."""
    if isinstance(value, _ChumpyObject):
        state = value.__dict__.get("_state", {})
        if "x" not in state:
            raise ModelFileError(
                f"{source}: key {key!r} is a chumpy expression ({value._chumpy_class}) without a stored value; "
                "it cannot be evaluated without chumpy. Convert the file once with chumpy installed "
                "(replace each chumpy object by np.asarray(obj))"
            )
        return dense_array(state["x"], key, source)
    if isinstance(value, _SparseMatrix):
        st = value.__dict__.get("_state", {})
        shape = st.get("_shape", st.get("shape"))
        try:
            shape = tuple(int(s) for s in shape)
            out = np.zeros(shape, dtype=np.float64)
            cls = value._sparse_class.rsplit(".", 1)[-1]
            data = np.asarray(st["data"], dtype=np.float64)
            if cls.startswith(("csc", "csr")):
                indices = np.asarray(st["indices"], dtype=np.int64)
                indptr = np.asarray(st["indptr"], dtype=np.int64)
                major = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
                rows, cols = (indices, major) if cls.startswith("csc") else (major, indices)
            elif cls.startswith("coo"):
                rows = np.asarray(st["row"], dtype=np.int64)
                cols = np.asarray(st["col"], dtype=np.int64)
            else:
                raise KeyError(f"unsupported sparse format {cls}")
            np.add.at(out, (rows, cols), data)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ModelFileError(f"{source}: key {key!r} is a scipy.sparse matrix that cannot be read ({type(exc).__name__}: {exc})") from None
        return out
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise ModelFileError(f"{source}: key {key!r} holds Python objects, not a numeric array")
        return value
    try:
        arr = np.asarray(value)
    except Exception as exc:  # noqa: BLE001
        raise ModelFileError(f"{source}: key {key!r} is not an array ({type(value).__name__}: {exc})") from None
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise ModelFileError(f"{source}: key {key!r} is not a numeric array (got {type(value).__name__})")
    return arr


def read_model_file(path: os.PathLike, keys: Iterable[str], optional: Iterable[str] = ()) -> dict[str, np.ndarray]:
    """The arrays ``keys`` (required) and ``optional`` (when present) of a model file.

    Args:
        path: a ``.npz`` or ``.pkl`` file (SMPL-X, MANO, SMPL-family layout).
        keys: keys that must be present; optional: keys read only if present.
    Returns:
        ``{key: numpy array}`` (chumpy and sparse values turned into dense arrays).
    Raises:
        ModelFileError: missing / unreadable file, a refused pickle class, a missing key (the
            message lists the file's keys), or a value that is not a numeric array.
    """
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise ModelFileError(f"no model file at {src}")
    keys, optional = list(keys), list(optional)
    if path.suffix == ".npz":
        try:
            npz = np.load(path, allow_pickle=False)
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise ModelFileError(f"{src}: not a readable .npz file ({type(exc).__name__}: {exc})") from None
        with npz:
            present = list(npz.files)
            _check_keys(src, keys, present)
            out = {}
            for k in keys + [k for k in optional if k in present]:
                try:
                    out[k] = dense_array(npz[k], k, src)
                except ValueError as exc:
                    if isinstance(exc, ModelFileError):
                        raise
                    raise ModelFileError(f"{src}: key {k!r} cannot be read without pickle ({exc})") from None
            return out
    if path.suffix == ".pkl":
        try:
            with open(path, "rb") as f:
                obj = _ModelUnpickler(f, src).load()
        except ModelFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - truncated / garbage file
            raise ModelFileError(f"{src}: not a readable pickle ({type(exc).__name__}: {exc})") from None
        if not isinstance(obj, dict):
            raise ModelFileError(f"{src}: expected a pickled dict of arrays, got {type(obj).__name__}")
        present = [str(k) for k in obj]
        _check_keys(src, keys, present)
        return {k: dense_array(obj[k], k, src) for k in keys + [k for k in optional if k in obj]}
    raise ModelFileError(f"{src}: unknown model file type {path.suffix!r} (expected .npz or .pkl)")


def _check_keys(src: str, keys: list[str], present: list[str]) -> None:
    missing = [k for k in keys if k not in present]
    if missing:
        raise ModelFileError(f"{src}: missing key(s) {missing}; the file has {sorted(present)}")


def check_shape(src: str, key: str, arr: np.ndarray, expected: tuple, what: str) -> None:
    """Raise :class:`ModelFileError` unless ``arr.shape`` matches ``expected`` (None = any size)."""
    ok = arr.ndim == len(expected) and all(e is None or s == e for s, e in zip(arr.shape, expected))
    if not ok:
        exp = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise ModelFileError(f"{src}: key {key!r} ({what}) has shape {tuple(arr.shape)}, expected {exp}")
