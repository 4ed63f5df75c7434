"""Reading the pickles that FLAME files are made of, without running anything they say.

FLAME's `generic_model.pkl` (chumpy era, Python 2), FLAME 2023's pickles and DECA's
`landmark_embedding.npy` (an `np.save`d dict, i.e. a pickle behind an .npy header)
are all pickles. Unpickling calls whatever globals the file names, so a hostile
file runs code the moment it is opened. This unpickler resolves only what real
files use, each replaced by a function or class that cannot call anything else:

- numpy arrays, dtypes and scalars (`numpy.core.*` as Python-2-era files name
  them, `numpy._core.*` as numpy 2 writes them), rebuilt only as plain ndarrays;
- `set`/`frozenset` (chumpy's `Ch.__getstate__` pickles `_dirty_vars`, a set);
- `copy_reg._reconstructor`/`copyreg.__newobj__`-style object creation, only for
  the inert stand-ins below;
- `_codecs.encode(text, 'latin1')`, which Python 3 writes for bytes at protocol 2;
- chumpy classes and scipy sparse matrices, as stand-ins that only keep their state.

Anything else is refused with one line naming the global.
"""
from __future__ import annotations

import ast
import io
import pickle
import struct
from pathlib import Path

import numpy as np

from ..errors import ImavatarError


class Recorded:
    """Stand-in for a chumpy or scipy object: keeps the pickled state, runs nothing."""

    kind = "object"
    global_name = ""

    def __init__(self, *args, **kwargs):
        self.args = args

    def __setstate__(self, state):
        self.state = state


class ChumpyStandIn(Recorded):
    kind = "chumpy"


class SparseStandIn(Recorded):
    kind = "sparse"


_SPARSE_FORMATS = {"csc_matrix": "csc", "csr_matrix": "csr", "coo_matrix": "coo"}
_SPARSE_CLASSES = {name: type(f"Sparse_{fmt}", (SparseStandIn,), {"global_name": name, "format": fmt})
                   for name, fmt in _SPARSE_FORMATS.items()}


def _ndarray_reconstruct(cls, shape, typecode):
    # numpy's _reconstruct(subtype, shape, dtype), limited to plain ndarrays
    if cls is not np.ndarray:
        raise pickle.UnpicklingError(f"refusing to reconstruct an array of type {cls!r}")
    return np.ndarray.__new__(np.ndarray, shape, typecode)


def _frombuffer(buffer, dtype, shape, order):
    # numpy's protocol-5 array reduction: bytes -> array, nothing else
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise pickle.UnpicklingError("refusing a buffer-backed array of objects")
    return np.frombuffer(buffer, dtype=dtype).reshape(shape, order=order)


def _scalar(dtype, data=None):
    if not isinstance(dtype, np.dtype):
        raise pickle.UnpicklingError("refusing a numpy scalar without a dtype")
    if dtype.hasobject:  # an object scalar is the object itself
        return data
    return np.frombuffer(data if isinstance(data, bytes) else str(data).encode("latin1"), dtype=dtype)[0]


def _dtype(obj, align=False, copy=False):
    if not isinstance(obj, str):  # dtype(str) only: a dict or object argument could name attributes
        raise pickle.UnpicklingError(f"refusing a numpy dtype built from {type(obj).__name__}")
    return np.dtype(obj, align=bool(align), copy=bool(copy))


def _codecs_encode(text, encoding="utf-8", errors="strict"):
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise pickle.UnpicklingError(f"refusing _codecs.encode with encoding {encoding!r}")
    return text.encode("latin1")


def _reconstructor(cls, base, state):
    # copyreg._reconstructor, limited to the stand-ins and plain arrays find_class hands out
    if isinstance(cls, type) and issubclass(cls, Recorded):
        return cls()
    if cls is np.ndarray:
        return np.ndarray.__new__(cls, (0,))
    raise pickle.UnpicklingError(f"refusing to reconstruct {cls!r}")


def _plain_set(items=()):
    return set(_plain_items(items))


def _plain_frozenset(items=()):
    return frozenset(_plain_items(items))


def _plain_items(items):
    if not isinstance(items, (list, tuple, set, frozenset)):
        raise pickle.UnpicklingError(f"refusing a set built from {type(items).__name__}")
    return items


_object = object  # the `base` argument of copy_reg._reconstructor; never called by us

# (module, name) -> the callable that stands for it; both numpy 1.x and 2.x module names
_GLOBALS = {}
for _core in ("numpy.core", "numpy._core"):
    _GLOBALS[(f"{_core}.multiarray", "_reconstruct")] = _ndarray_reconstruct
    _GLOBALS[(f"{_core}.multiarray", "scalar")] = _scalar
    _GLOBALS[(f"{_core}.numeric", "_frombuffer")] = _frombuffer
for _builtins in ("__builtin__", "builtins"):
    _GLOBALS[(_builtins, "set")] = _plain_set
    _GLOBALS[(_builtins, "frozenset")] = _plain_frozenset
    _GLOBALS[(_builtins, "object")] = _object
_GLOBALS.update({
    ("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): _dtype,
    ("copy_reg", "_reconstructor"): _reconstructor, ("copyreg", "_reconstructor"): _reconstructor,
    ("_codecs", "encode"): _codecs_encode,
})


def allowed_global(module: str, name: str):
    """The stand-in for a global a FLAME-era pickle may name, or None when it is refused."""
    if (module, name) in _GLOBALS:
        return _GLOBALS[(module, name)]
    if module.split(".")[0] == "chumpy":  # Ch and its operators: only their state is kept
        return ChumpyStandIn
    if module.startswith("scipy.sparse") and name in _SPARSE_CLASSES:
        return _SPARSE_CLASSES[name]
    return None


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that only knows numpy arrays, plain sets and inert chumpy/scipy stand-ins."""

    def find_class(self, module: str, name: str):
        found = allowed_global(module, name)
        if found is None:
            raise pickle.UnpicklingError(f"refusing to load global '{module}.{name}'")
        return found

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("refusing a persistent reference")


def restricted_load(data: bytes, source: str = "pickle", what: str = "FLAME pickle"):
    """Unpickle `data` with the restricted unpickler; any refusal is an ImavatarError naming `source`."""
    try:
        return RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
    except ImavatarError:
        raise
    except RecursionError:
        raise ImavatarError(f"{source}: not a loadable {what} (nested too deeply)") from None
    except Exception as err:  # a fuzzed or hostile file can fail in many ways
        msg = str(err).splitlines()[0] if str(err) else ""
        raise ImavatarError(f"{source}: not a loadable {what} ({type(err).__name__}: {msg})") from None


_NPY_MAGIC = b"\x93NUMPY"


def read_npy(path: str | Path, what: str = "array file"):
    """An .npy file; an object array (np.save of a dict or list) goes through the restricted unpickler.

    -> np.ndarray, or the unpickled object of a 0-d object array (e.g. DECA's dict).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ImavatarError(f"{path}: cannot read ({err.strerror or err})") from None
    if not data.startswith(_NPY_MAGIC) or len(data) < 10:
        raise ImavatarError(f"{path}: not an .npy file (no numpy header)")
    major = data[6]
    if major == 1:
        (hlen,), start = struct.unpack("<H", data[8:10]), 10
    elif major in (2, 3):
        if len(data) < 12:
            raise ImavatarError(f"{path}: truncated .npy header")
        (hlen,), start = struct.unpack("<I", data[8:12]), 12
    else:
        raise ImavatarError(f"{path}: unknown .npy format version {major}")
    try:
        header = ast.literal_eval(data[start:start + hlen].decode("utf-8" if major == 3 else "latin1"))
        descr, shape = header["descr"], tuple(header["shape"])
    except Exception:
        raise ImavatarError(f"{path}: corrupt .npy header") from None
    payload = data[start + hlen:]
    if descr not in ("|O", "O"):
        try:
            return np.load(io.BytesIO(data), allow_pickle=False)
        except Exception as err:
            raise ImavatarError(f"{path}: corrupt .npy file ({type(err).__name__})") from None
    obj = restricted_load(payload, str(path), what)
    if isinstance(obj, np.ndarray) and obj.shape == () and shape == ():
        return obj.item()
    return obj


def read_untrusted(path: str | Path, what: str):
    """A file a user points us at, by its suffix: .npz (arrays only), .npy (read_npy), else a pickle
    through the restricted unpickler. `what` names it in errors ("FLAME model", ...)."""
    path = Path(path)
    if not path.is_file():
        raise ImavatarError(f"{path}: {what} file not found")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception as err:
            raise ImavatarError(f"{path}: not a readable .npz {what} ({type(err).__name__})") from None
    if path.suffix == ".npy":
        return read_npy(path, what)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ImavatarError(f"{path}: cannot read ({err.strerror or err})") from None
    return restricted_load(data, str(path), what)
