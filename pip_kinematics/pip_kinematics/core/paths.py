"""Where the shared, read-only data lives (never copied into the repository).

Order: the ``PIP_SHARED_DIR`` environment variable; else a ``shared/`` folder beside the repository checkout
(``<checkout>/../shared``, the layout of developer machines and CI); else, for a clone of a LOCAL repository
(``git clone . /tmp/x``), the ``shared/`` beside that origin repository; else ``./shared``.
"""
from __future__ import annotations

import functools
import os
import subprocess
from pathlib import Path

_REPO = Path(__file__).resolve().parents[3]


def shared_dir() -> Path:
    """Root of the shared material (``design/``, ``data/``)."""
    env = os.environ.get("PIP_SHARED_DIR")
    if env:
        return Path(env)
    for cand in (_REPO.parent / "shared", Path.cwd().parent / "shared", _origin_sibling(), Path.cwd() / "shared"):
        if cand is not None and (cand / "data").is_dir():
            return cand
    return _REPO.parent / "shared"


@functools.lru_cache(maxsize=None)
def _origin_sibling(repo: Path = _REPO) -> Path | None:
    """``<origin>/../shared`` when this checkout's ``origin`` remote is a local directory, else None."""
    try:
        url = subprocess.run(["git", "-C", str(repo), "config", "--get", "remote.origin.url"], capture_output=True,
                             text=True, timeout=5, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    if url.startswith("file://"):
        url = url[len("file://"):]
    origin = Path(url)
    return origin.resolve().parent / "shared" if url and origin.is_absolute() and origin.is_dir() else None


def mocap_dir() -> Path:
    """The CMU motion-capture folder (``cmu_bvh``, ``cmu_amc``, ``cmu_bvh_31joint``, ``cmu_bvh_3dsmax``):
    ``$PIP_MOCAP_DIR`` if set, else ``<shared>/data/mocap``."""
    env = os.environ.get("PIP_MOCAP_DIR")
    return Path(env) if env else shared_dir() / "data" / "mocap"


def mocap_dirs() -> list[Path]:
    """Every shared mocap folder: :func:`mocap_dir` and, when it exists, ``mocap_extra`` beside it (later
    additions, same formats)."""
    extra = shared_dir() / "data" / "mocap_extra"
    return [mocap_dir()] + ([extra] if extra.is_dir() else [])


def anthropometry_csv() -> Path:
    """de Leva (1996) segment parameters."""
    return shared_dir() / "data" / "anthropometry" / "de_leva_1996.csv"
