"""A restricted unpickler for untrusted dataset files (DIP-IMU, TotalCapture, SMPL ``.pkl``).

``pickle.load`` runs whatever callables a file names, so a downloaded ``.pkl`` can execute code. :func:`load`
resolves ONLY these globals; any other (``os.system``, ``subprocess.Popen``, ``builtins.eval``, any class) raises
:class:`MotionFileError` naming the file and the refused global, before anything is called:

* numpy array reconstruction, under the numpy 1 and numpy 2 module names: ``numpy.core.multiarray._reconstruct`` /
  ``numpy._core.multiarray._reconstruct``, ``...multiarray.scalar``, ``numpy.core.numeric._frombuffer`` /
  ``numpy._core.numeric._frombuffer`` (protocol 5), ``numpy.ndarray``, ``numpy.dtype``;
* plain containers that protocol 0-2 pickles spell as globals: ``set``, ``frozenset`` (``__builtin__`` in Python 2
  files), plus ``_codecs.encode`` restricted to latin-1 (how Python 3 writes ``bytes`` at protocol <= 2);
  dict, list, tuple, str, numbers need no global;
* SMPL model files only: ``chumpy.ch.Ch`` becomes :class:`ChumpyArray`, a stand-in that keeps the ``x`` array of
  its pickled state (chumpy is never imported), and ``scipy.sparse[._]csc.csc_matrix`` becomes
  :class:`CscMatrix`, which keeps ``data``/``indices``/``indptr``/``shape``; both are turned into dense
  ``numpy.ndarray`` by :func:`load` (``plain=True``). ``copy_reg._reconstructor`` (protocol 0/1 form of
  "instantiate a class") is allowed for these two stand-ins only. Derived chumpy expressions
  (``chumpy.reordering``, ``chumpy.ch_ops``) are refused: they hold no array of their own.

Python 2 pickles are read with ``encoding="latin1"`` (the only encoding that round-trips numpy's raw byte strings).
"""
from __future__ import annotations

import _compat_pickle
import gzip
import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from .errors import MotionFileError

__all__ = ["ChumpyArray", "CscMatrix", "load", "loads", "to_plain"]

try:  # numpy >= 2
    from numpy._core import multiarray as _multiarray
    from numpy._core import numeric as _numeric
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray  # type: ignore[no-redef]
    from numpy.core import numeric as _numeric  # type: ignore[no-redef]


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

    def __array__(self, dtype=None, copy=None):
        return np.asarray(to_plain(self.x), dtype=dtype)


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
        st = self.state
        shape = st.get("_shape", st.get("shape"))
        try:
            rows, cols = (int(v) for v in shape)
            data = np.asarray(st["data"], dtype=np.float64).ravel()
            indices = np.asarray(st["indices"]).astype(np.int64).ravel()
            indptr = np.asarray(st["indptr"]).astype(np.int64).ravel()
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"csc_matrix: missing or malformed data/indices/indptr/shape ({exc})") from None
        if (rows < 0 or cols < 0 or indptr.shape != (cols + 1,) or indptr[0] != 0 or np.any(np.diff(indptr) < 0)
                or indptr[-1] != data.size or indices.size != data.size
                or (indices.size and (indices.min() < 0 or indices.max() >= rows))):
            raise ValueError(f"csc_matrix: inconsistent structure (shape {rows}x{cols}, {data.size} entries)")
        dense = np.zeros((rows, cols))
        col = np.repeat(np.arange(cols), np.diff(indptr))
        np.add.at(dense, (indices, col), data)
        return dense


def _encode_latin1(text: str, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """``_codecs.encode`` as Python 3 protocol-2 pickles use it for ``bytes``: latin-1 only."""
    if encoding.lower().replace("_", "-") not in ("latin1", "latin-1", "iso-8859-1") or not isinstance(text, str):
        raise pickle.UnpicklingError(f"_codecs.encode with encoding {encoding!r} is not allowed")
    return text.encode("latin1")


_STANDINS = (ChumpyArray, CscMatrix)


def _reconstructor(cls: Any, base: Any, state: Any) -> Any:
    """``copy_reg._reconstructor`` restricted to the stand-in classes (protocol 0/1 class instantiation)."""
    if cls not in _STANDINS or base is not object:
        raise pickle.UnpicklingError("copy_reg._reconstructor is only allowed for chumpy / csc_matrix objects")
    return cls()


_NUMPY_MODULES = ("numpy.core.multiarray", "numpy._core.multiarray")
_ALLOWED: dict[tuple[str, str], Any] = {
    **{(m, "_reconstruct"): _multiarray._reconstruct for m in _NUMPY_MODULES},
    **{(m, "scalar"): _multiarray.scalar for m in _NUMPY_MODULES},
    ("numpy.core.numeric", "_frombuffer"): _numeric._frombuffer,
    ("numpy._core.numeric", "_frombuffer"): _numeric._frombuffer,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("_codecs", "encode"): _encode_latin1,
}
_SMPL_EXTRA: dict[tuple[str, str], Any] = {
    ("chumpy.ch", "Ch"): ChumpyArray,
    ("chumpy", "Ch"): ChumpyArray,
    ("scipy.sparse.csc", "csc_matrix"): CscMatrix,
    ("scipy.sparse._csc", "csc_matrix"): CscMatrix,
    ("copyreg", "_reconstructor"): _reconstructor,  # Python 2's copy_reg, renamed by fix_imports
}


class _RefusedGlobal(pickle.UnpicklingError):
    def __init__(self, module: str, name: str) -> None:
        super().__init__(f"refused global {module}.{name}: only numpy arrays and plain containers are allowed")
        self.global_name = f"{module}.{name}"


class _RestrictedUnpickler(pickle.Unpickler):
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
        raise pickle.UnpicklingError("persistent ids are not allowed")


def to_plain(obj: Any) -> Any:
    """Replace the :class:`ChumpyArray` / :class:`CscMatrix` stand-ins in ``obj`` by dense numpy arrays."""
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
    return obj


def loads(data: bytes, *, path: str | Path = "<bytes>", smpl: bool = False, plain: bool = True) -> Any:
    """Unpickle ``data`` with the restrictions above. ``smpl=True`` also admits the chumpy / csc stand-ins.

    Raises :class:`MotionFileError` for a refused global (field = the global's dotted name, e.g.
    ``"FILE:posix.system: refused global ..."``) or a malformed/truncated pickle (field ``"pickle"``).
    """
    try:
        obj = _RestrictedUnpickler(io.BytesIO(data), smpl=smpl).load()
        return to_plain(obj) if plain else obj
    except _RefusedGlobal as exc:
        raise MotionFileError(str(path), None, str(exc), field=exc.global_name) from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError,
            OverflowError, MemoryError, UnicodeDecodeError) as exc:
        msg = str(exc) or type(exc).__name__
        if isinstance(exc, EOFError):
            msg = "truncated pickle (unexpected end of data)"
        raise MotionFileError(str(path), None, f"not a readable pickle: {msg}", field="pickle") from None


def load(path: str | Path, *, smpl: bool = False, plain: bool = True) -> Any:
    """Read and unpickle ``path`` (plain or gzip-compressed) with :func:`loads`."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
    except (OSError, EOFError) as exc:
        raise MotionFileError(str(path), None, f"cannot read: {exc}") from None
    return loads(raw, path=path, smpl=smpl, plain=plain)

