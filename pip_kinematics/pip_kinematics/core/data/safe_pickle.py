"""A restricted unpickler for untrusted dataset files (DIP-IMU, TotalCapture, SMPL ``.pkl``).

``pickle.load`` runs whatever callables a file names, so a downloaded ``.pkl`` can execute code. :func:`load`
resolves ONLY these globals; any other (``os.system``, ``subprocess.Popen``, ``builtins.eval``, any class) raises
:class:`MotionFileError` naming the file and the refused global, before anything is called:

* numpy array reconstruction, under the numpy 1 and numpy 2 module names: ``numpy.core.multiarray._reconstruct``
  / ``numpy._core.multiarray._reconstruct``, ``...multiarray.scalar``, ``numpy.core.numeric._frombuffer`` /
  ``numpy._core.numeric._frombuffer`` (protocol 5), ``numpy.ndarray``, ``numpy.dtype``;
* plain containers that protocol 0-2 pickles spell as globals: ``set``, ``frozenset`` (``__builtin__`` in Python 2
  files), plus ``_codecs.encode`` restricted to latin-1 (how Python 3 writes ``bytes`` at protocol <= 2);
  dict, list, tuple, str and numbers need no global;
* SMPL model files only (``smpl=True``): ``chumpy.ch.Ch`` becomes :class:`ChumpyArray`, a stand-in that keeps
  the ``x`` array of its pickled state (chumpy is never imported), and ``scipy.sparse[._]csc.csc_matrix`` becomes
  :class:`CscMatrix`, which keeps ``data``/``indices``/``indptr``/``shape``; :func:`load` turns both into dense
  ``numpy.ndarray`` (``plain=True``). ``copy_reg._reconstructor`` (protocol 0/1 form of "instantiate a class")
  is allowed for these two stand-ins only. Derived chumpy expressions (``chumpy.reordering``, ``chumpy.ch_ops``)
  are refused: they hold no array of their own.

numpy's own ``_reconstruct`` / ``dtype.__setstate__`` / ``ndarray.__setstate__`` are NOT called with the file's
arguments: they trust their input (a fuzzed pickle crashed the interpreter through them). The names above resolve
to stand-ins that record the arguments; arrays are then built from VALIDATED parts only (a plain numeric, bool,
complex, byte-string, unicode or object dtype with an explicit byte order; non-negative shape; raw data of exactly
``prod(shape) * itemsize`` bytes) with ``np.frombuffer(...).copy()``. Structured, sub-array and datetime dtypes are
refused. Python 2 pickles are read with ``encoding="latin1"`` (the only encoding that round-trips numpy's raw
byte strings).
"""
from __future__ import annotations

import _compat_pickle
import io
import math
import pickle
import re
from pathlib import Path
from typing import Any

import numpy as np

from pip_kinematics.core.data.errors import MotionFileError

__all__ = ["ChumpyArray", "CscMatrix", "load", "loads", "to_plain"]

_MAX_ELEMENTS = 2**31   # refuse absurd shapes before allocating
#: Largest pickle accepted, on disk and inflated (bytes). Real DIP-IMU / TotalCapture pickles are tens of MB and
#: the SMPL model files ~40-130 MB; beyond 256 MiB a file is not one of them (gzip bombs are refused while
#: inflating, in constant memory: :func:`.source.read_bytes`).
MAX_PICKLE_BYTES = 256 * 2**20
#: Largest dense matrix a sparse (csc) stand-in may expand to (elements): the SMPL J_regressor is 24 x 6890.
_MAX_DENSE_ELEMENTS = 2**25


class _Refused(pickle.UnpicklingError):
    """A structurally valid pickle asking for something not allowed (message names it)."""


# --- numpy stand-ins ---------------------------------------------------------------------------------

class _NdarrayMarker:
    """What ``numpy.ndarray`` resolves to: only usable as the first argument of ``_reconstruct``."""

    def __new__(cls, *args: Any, **kwargs: Any):
        raise _Refused("numpy.ndarray may only appear as the class argument of _reconstruct")


_DTYPE_SPEC = re.compile(r"^(?:[?bBhHiIlLqQefdgFDG]|[biufc]\d{1,2}|[SU]\d{0,9}|O\d?)$")
_BYTE_ORDERS = {"<", ">", "|", "="}


class _DTypeSpec:
    """Stand-in for ``numpy.dtype(spec, align, copy)`` + ``__setstate__``; :meth:`resolve` validates."""

    def __init__(self, spec: Any = None, align: Any = False, copy: Any = True) -> None:
        self.spec, self.state = spec, None
        self._dtype: np.dtype | None = None

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def resolve(self) -> np.dtype:
        if self._dtype is not None:
            return self._dtype
        spec, st = self.spec, self.state
        if not isinstance(spec, str) or not _DTYPE_SPEC.match(spec):
            raise _Refused(f"numpy dtype {spec!r} is not allowed (plain numeric, bool, string or object only)")
        order, elsize = "|", -1
        if st is not None:
            if not (isinstance(st, tuple) and len(st) >= 8 and isinstance(st[0], int)):
                raise pickle.UnpicklingError(f"malformed numpy dtype state {st!r:.80}")
            order, sub, names, fields, elsize = st[1], st[2], st[3], st[4], st[5]
            if sub is not None or names is not None or fields is not None:
                raise _Refused("structured / sub-array numpy dtypes are not allowed")
            if order not in _BYTE_ORDERS or not isinstance(elsize, int):
                raise pickle.UnpicklingError(f"malformed numpy dtype state {st!r:.80}")
        kind = spec[0]
        if kind in "SU" and isinstance(elsize, int) and elsize > 0:
            n = elsize // 4 if kind == "U" else elsize
            if kind == "U" and elsize % 4:
                raise pickle.UnpicklingError(f"unicode dtype with item size {elsize}")
            spec = f"{kind}{n}"
        if kind == "O":
            spec = "O"
        try:
            dt = np.dtype(spec)
        except TypeError as exc:
            raise pickle.UnpicklingError(f"bad numpy dtype {spec!r}: {exc}") from None
        if order in "<>" and dt.itemsize > 1 and kind not in "SO":
            dt = dt.newbyteorder(order)
        self._dtype = dt
        return dt


def _dtype_of(d: Any) -> np.dtype:
    if isinstance(d, _DTypeSpec):
        return d.resolve()
    raise pickle.UnpicklingError(f"expected a numpy dtype, got {type(d).__name__}")


def _shape_of(shape: Any) -> tuple[int, ...]:
    if isinstance(shape, int) and not isinstance(shape, bool):
        shape = (shape,)
    if not (isinstance(shape, (tuple, list)) and len(shape) <= 32
            and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
        raise pickle.UnpicklingError(f"bad array shape {shape!r:.80}")
    if math.prod(shape) > _MAX_ELEMENTS:
        raise _Refused(f"array of shape {tuple(shape)} is too large")
    return tuple(shape)


def _raw_bytes(raw: Any) -> bytes:
    if isinstance(raw, str):                       # Python 2 str read with encoding="latin1"
        return raw.encode("latin1")
    if isinstance(raw, (bytes, bytearray)):
        return bytes(raw)
    if isinstance(raw, pickle.PickleBuffer):
        return bytes(raw.raw())
    raise pickle.UnpicklingError(f"array data must be bytes, got {type(raw).__name__}")


def _build_array(shape: Any, dtype: Any, fortran: Any, raw: Any) -> np.ndarray:
    shape = _shape_of(shape)
    dt = _dtype_of(dtype)
    order = "F" if fortran else "C"
    n = math.prod(shape)
    if dt.hasobject:
        if not isinstance(raw, list) or len(raw) != n:
            raise pickle.UnpicklingError(f"object array of shape {shape} needs a list of {n} items")
        out = np.empty(n, dtype=object)
        for i, v in enumerate(raw):
            out[i] = v
        return out.reshape(shape, order=order)
    data = _raw_bytes(raw)
    if len(data) != n * dt.itemsize:
        raise pickle.UnpicklingError(f"array of shape {shape} and dtype {dt} needs {n * dt.itemsize} bytes, "
                                     f"got {len(data)}")
    return np.frombuffer(data, dtype=dt, count=n).reshape(shape, order=order).copy()


class _ArrayStandIn:
    """What ``_reconstruct(ndarray, (0,), 'b')`` returns; BUILD supplies (version, shape, dtype, fortran, raw)."""

    def __init__(self) -> None:
        self.array: np.ndarray | None = None

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 5:
            state = state[1:]
        if not (isinstance(state, tuple) and len(state) == 4):
            raise pickle.UnpicklingError("malformed numpy array state")
        self.array = _build_array(*state)


def _reconstruct(cls: Any, shape: Any = (0,), typecode: Any = b"b") -> _ArrayStandIn:
    if cls is not _NdarrayMarker:
        raise _Refused("_reconstruct may only build numpy.ndarray")
    return _ArrayStandIn()


def _scalar(dtype: Any, data: Any = None) -> Any:
    dt = _dtype_of(dtype)
    if dt.hasobject:
        return data
    raw = _raw_bytes(data)
    if len(raw) != dt.itemsize:
        raise pickle.UnpicklingError(f"numpy scalar of dtype {dt} needs {dt.itemsize} bytes, got {len(raw)}")
    return np.frombuffer(raw, dtype=dt, count=1)[0]   # a scalar: a copy, not a view of ``raw``


def _frombuffer(buf: Any, dtype: Any, shape: Any, order: Any) -> np.ndarray:
    if order not in ("C", "F"):
        raise pickle.UnpicklingError(f"bad array order {order!r}")
    if _dtype_of(dtype).hasobject:
        raise _Refused("object arrays cannot come from a buffer")
    return _build_array(shape, dtype, order == "F", buf)


# --- SMPL stand-ins ----------------------------------------------------------------------------------

class ChumpyArray:
    """Stand-in for ``chumpy.ch.Ch``: records the ``x`` array of the pickled state, nothing else."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.x: Any = None

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict state, slot state)
            state = state[0]
        if not isinstance(state, dict) or "x" not in state:
            raise pickle.UnpicklingError("chumpy.ch.Ch state without an 'x' array")
        self.x = state["x"]


class CscMatrix:
    """Stand-in for ``scipy.sparse.csc_matrix``: ``data``, ``indices``, ``indptr`` and ``shape``; :meth:`toarray`."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.state: dict = {}

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:
            state = state[0]
        if not isinstance(state, dict):
            raise pickle.UnpicklingError("scipy.sparse.csc_matrix state is not a dict")
        self.state = state

    def toarray(self) -> np.ndarray:
        """Dense float64 array; validates the compressed-column structure."""
        st = {k: to_plain(v) for k, v in self.state.items()}
        shape = st.get("_shape", st.get("shape"))
        try:
            rows, cols = (int(v) for v in shape)
            data = np.asarray(st["data"], dtype=np.float64).ravel()
            indices = np.asarray(st["indices"]).astype(np.int64).ravel()
            indptr = np.asarray(st["indptr"]).astype(np.int64).ravel()
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"csc_matrix: missing or malformed data/indices/indptr/shape ({exc})") from None
        if (rows < 0 or cols < 0 or rows * cols > _MAX_DENSE_ELEMENTS or indptr.shape != (cols + 1,) or indptr[0] != 0
                or np.any(np.diff(indptr) < 0) or indptr[-1] != data.size or indices.size != data.size
                or (indices.size and (indices.min() < 0 or indices.max() >= rows))):
            raise ValueError(f"csc_matrix: inconsistent structure (shape {rows}x{cols}, {data.size} entries)")
        dense = np.zeros((rows, cols))
        col = np.repeat(np.arange(cols), np.diff(indptr))
        np.add.at(dense, (indices, col), data)
        return dense


_STANDINS = (ChumpyArray, CscMatrix)


def _reconstructor(cls: Any, base: Any, state: Any) -> Any:
    """``copy_reg._reconstructor`` restricted to the SMPL stand-ins (protocol 0/1 class instantiation)."""
    if cls not in _STANDINS or base is not object:
        raise _Refused("copy_reg._reconstructor is only allowed for chumpy / csc_matrix objects")
    return cls()


def _encode_latin1(text: Any, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """``_codecs.encode`` as Python 3 protocol-2 pickles use it for ``bytes``: latin-1 only."""
    if not isinstance(encoding, str) or encoding.lower().replace("_", "-") not in ("latin1", "latin-1",
                                                                                 "iso-8859-1"):
        raise _Refused(f"_codecs.encode with encoding {encoding!r} is not allowed")
    if not isinstance(text, str):
        raise pickle.UnpicklingError("_codecs.encode of a non-string")
    return text.encode("latin1")


# --- the unpickler -----------------------------------------------------------------------------------

_ALLOWED: dict[tuple[str, str], Any] = {
    **{(m, "_reconstruct"): _reconstruct for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
    **{(m, "scalar"): _scalar for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
    **{(m, "_frombuffer"): _frombuffer for m in ("numpy.core.numeric", "numpy._core.numeric")},
    ("numpy", "ndarray"): _NdarrayMarker,
    ("numpy", "dtype"): _DTypeSpec,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("_codecs", "encode"): _encode_latin1,
}
_SMPL_EXTRA: dict[tuple[str, str], Any] = {
    ("chumpy.ch", "Ch"): ChumpyArray,
    ("chumpy", "Ch"): ChumpyArray,
    ("scipy.sparse.csc", "csc_matrix"): CscMatrix,
    ("scipy.sparse._csc", "csc_matrix"): CscMatrix,
    ("copyreg", "_reconstructor"): _reconstructor,  # Python 2's copy_reg, renamed below
}


class _RefusedGlobal(_Refused):
    def __init__(self, module: str, name: str) -> None:
        super().__init__(f"refused global {module}.{name}: only numpy arrays and plain containers are allowed")
        self.global_name = f"{module}.{name}"


_BUILDABLE = (_DTypeSpec, _ArrayStandIn, ChumpyArray, CscMatrix)


class _RestrictedUnpickler(pickle._Unpickler):
    """The pure-Python unpickler (the C one leaks buffer exports on some malformed input, and its BUILD would let
    a file set attributes on any object, our stand-in classes included) with an allow-list ``find_class`` and a
    BUILD that only feeds ``__setstate__`` of stand-in instances."""

    dispatch = pickle._Unpickler.dispatch.copy()

    def _load_build(self) -> None:
        state = self.stack.pop()
        inst = self.stack[-1]
        if type(inst) not in _BUILDABLE:
            raise _Refused(f"setting the state of a {type(inst).__name__} object is not allowed")
        inst.__setstate__(state)

    dispatch[pickle.BUILD[0]] = _load_build

    def __init__(self, file: io.BufferedIOBase, *, smpl: bool) -> None:
        super().__init__(file, encoding="latin1", fix_imports=True)
        self._allowed = {**_ALLOWED, **_SMPL_EXTRA} if smpl else _ALLOWED

    def find_class(self, module: str, name: str) -> Any:  # noqa: D102 - the whole point of this module
        key = (module, name)
        # Python 2 names (__builtin__, copy_reg, ...) as pickle's own fix_imports maps them; the mapped name must
        # still be on the allow-list.
        if key in _compat_pickle.NAME_MAPPING:
            key = _compat_pickle.NAME_MAPPING[key]
        elif module in _compat_pickle.IMPORT_MAPPING:
            key = (_compat_pickle.IMPORT_MAPPING[module], name)
        try:
            return self._allowed[key]
        except KeyError:
            raise _RefusedGlobal(module, name) from None

    def persistent_load(self, pid: Any) -> Any:
        raise _Refused("persistent ids are not allowed")


def to_plain(obj: Any) -> Any:
    """Replace every stand-in in ``obj`` (arrays, :class:`ChumpyArray`, :class:`CscMatrix`) by numpy arrays."""
    if isinstance(obj, _ArrayStandIn):
        if obj.array is None:
            raise pickle.UnpicklingError("numpy array without data (no BUILD)")
        return to_plain(obj.array) if obj.array.dtype.hasobject else obj.array
    if isinstance(obj, np.ndarray) and obj.dtype.hasobject:
        out = np.empty(obj.shape, dtype=object)
        for idx, v in np.ndenumerate(obj):
            out[idx] = to_plain(v)
        return out
    if isinstance(obj, ChumpyArray):
        return np.asarray(to_plain(getattr(obj, "x", None)))
    if isinstance(obj, CscMatrix):
        return obj.toarray()
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_plain(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(to_plain(v) for v in obj)
    if isinstance(obj, _DTypeSpec):
        return obj.resolve()
    if obj is _NdarrayMarker:
        return np.ndarray
    return obj


def loads(data: bytes, *, path: str | Path = "<bytes>", smpl: bool = False) -> Any:
    """Unpickle ``data`` with the restrictions above (``smpl=True`` also admits the chumpy / csc stand-ins) and
    return plain objects (dicts, lists, numpy arrays, ...).

    Raises :class:`MotionFileError` for a refused global (field = the global's dotted name, e.g.
    ``"FILE:posix.system: refused global ..."``) or a malformed/truncated pickle (field ``"pickle"``).
    """
    try:
        return to_plain(_RestrictedUnpickler(io.BytesIO(data), smpl=smpl).load())
    except _RefusedGlobal as exc:
        raise MotionFileError(str(path), None, str(exc), field=exc.global_name) from None
    except _Refused as exc:
        raise MotionFileError(str(path), None, f"refused: {exc}", field="pickle") from None
    except RecursionError:
        raise MotionFileError(str(path), None, "not a readable pickle: nested too deeply", field="pickle") from None
    except Exception as exc:  # noqa: BLE001 - any failure of a malformed stream is "not a readable pickle"
        msg = "truncated pickle (unexpected end of data)" if isinstance(exc, EOFError) else (str(exc) or
                                                                                             type(exc).__name__)
        raise MotionFileError(str(path), None, f"not a readable pickle: {msg}", field="pickle") from None


def load(path: str | Path, *, smpl: bool = False) -> Any:
    """Read and unpickle ``path`` (a regular file, plain or gzip-compressed, at most :data:`MAX_PICKLE_BYTES` on
    disk and inflated) with :func:`loads`."""
    from pip_kinematics.core.data.source import read_bytes

    raw = read_bytes(path, max_bytes=MAX_PICKLE_BYTES, max_decompressed=MAX_PICKLE_BYTES, what="pickle")
    return loads(raw, path=path, smpl=smpl)
