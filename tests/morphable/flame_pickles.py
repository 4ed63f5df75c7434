"""Pickles written the way real FLAME-era files are: Python 2 names and strings, chumpy's state.

`generic_model.pkl` was written by Python 2 with chumpy installed. Its arrays are
`chumpy.ch.Ch` objects whose pickled state is chumpy's `__getstate__` (the object's
`__dict__` minus `_parents` and `_cache`: `x`, the set `_dirty_vars`, `_itr`,
`_depends_on_deps`, ...), its regressor a `scipy.sparse.csc.csc_matrix`, its numpy
functions live in `numpy.core.multiarray`, builtins in `__builtin__` and strings are
byte strings. Python 3 writes none of this by itself, so this module's pickler emits
Python 2's string opcodes and renames numpy/scipy modules to their old names.
"""
from __future__ import annotations

import io
import pickle
import pickletools
import struct
import sys
import types

import numpy as np

# numpy 2 / scipy >= 1.8 module names -> what a Python 2 era file names
OLD_MODULES = {"numpy._core.multiarray": "numpy.core.multiarray", "numpy._core.numeric": "numpy.core.numeric",
               "scipy.sparse._csc": "scipy.sparse.csc", "scipy.sparse._csr": "scipy.sparse.csr"}


class _Py2Pickler(pickle._Pickler):
    """Protocol-2 pickler that writes bytes as Python 2 `str` (BINSTRING), not `_codecs.encode`."""

    dispatch = dict(pickle._Pickler.dispatch)

    def save_py2_str(self, obj: bytes):
        n = len(obj)
        self.write((pickle.SHORT_BINSTRING + bytes([n]) if n < 256 else pickle.BINSTRING + struct.pack("<i", n)) + obj)
        self.memoize(obj)

    dispatch[bytes] = save_py2_str


def _rename_globals(data: bytes) -> bytes:
    """Rewrite GLOBAL opcodes to Python 2 era module names (pickles hold no byte offsets)."""
    ops = list(pickletools.genops(data))
    out = io.BytesIO()
    for k, (op, arg, pos) in enumerate(ops):
        end = ops[k + 1][2] if k + 1 < len(ops) else len(data)
        if op.name == "GLOBAL":
            module, name = arg.split(" ")
            out.write(b"c" + OLD_MODULES.get(module, module).encode() + b"\n" + name.encode() + b"\n")
        else:
            out.write(data[pos:end])
    return out.getvalue()


def py2_dumps(obj, protocol: int = 2) -> bytes:
    buf = io.BytesIO()
    _Py2Pickler(buf, protocol=protocol, fix_imports=True).dump(obj)
    return _rename_globals(buf.getvalue())


def _py2(value):
    """Python 3 str -> bytes (Python 2's str), recursively through dicts, lists, tuples, sets."""
    if isinstance(value, str):
        return value.encode("latin1")
    if isinstance(value, dict):
        return {_py2(k): _py2(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set)):
        return type(value)(_py2(v) for v in value)
    return value


class FakeCh:
    """Pickles like chumpy.ch.Ch: chumpy's __getstate__ result, including the set `_dirty_vars`."""

    def __init__(self, x):
        self.x = x

    def __getstate__(self):
        return _py2({"x": self.x, "_dirty_vars": {"x", "_cache"}, "_itr": None, "_depends_on_deps": {},
                     "_make_dense": False, "_make_sparse": False})


def dump_real_format(raw: dict, protocol: int = 2) -> bytes:
    """The bytes of a generic_model.pkl as FLAME 2020 ships it (chumpy v_template/shapedirs/posedirs/weights)."""
    mod = types.ModuleType("chumpy.ch")
    FakeCh.__module__, FakeCh.__qualname__ = "chumpy.ch", "Ch"
    mod.Ch = FakeCh
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = types.ModuleType("chumpy"), mod
    try:
        chumpy_keys = ("v_template", "shapedirs", "posedirs", "weights")
        data = {k: (FakeCh(v) if k in chumpy_keys else v) for k, v in raw.items()}
        return py2_dumps(_py2(data), protocol)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def deca_embedding_npy(faces: np.ndarray, bary: np.ndarray, old_names: bool = True) -> bytes:
    """DECA's landmark_embedding.npy: np.save of a dict (a 0-d object array behind an .npy header).

    old_names: the pickle as numpy 1.x wrote it (protocol 3, `numpy.core.multiarray`);
    otherwise exactly what this numpy's np.save writes."""
    emb = {"static_lmk_faces_idx": faces[17:], "static_lmk_bary_coords": bary[17:],
           "dynamic_lmk_faces_idx": np.tile(faces[:17], (79, 1)), "dynamic_lmk_bary_coords": np.tile(bary[:17], (79, 1, 1)),
           "full_lmk_faces_idx": faces[None], "full_lmk_bary_coords": bary[None]}
    buf = io.BytesIO()
    np.save(buf, emb, allow_pickle=True)
    data = buf.getvalue()
    if not old_names:
        return data
    header_end = data.index(b"\n") + 1  # the .npy header ends with a newline; the pickle follows
    return data[:header_end] + _rename_globals(pickle.dumps(np.array(emb, dtype=object), protocol=3))


def pickle_globals(data: bytes) -> list[str]:
    """'module.name' of every global a pickle references (recorded by the restricted unpickler)."""
    from imavatar.morphable.safe_pickle import RestrictedUnpickler

    seen = set()

    class Recording(RestrictedUnpickler):
        def find_class(self, module, name):
            seen.add(f"{module}.{name}")
            return super().find_class(module, name)

    Recording(io.BytesIO(data), encoding="latin1").load()
    return sorted(seen)
