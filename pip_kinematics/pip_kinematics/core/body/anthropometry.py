"""de Leva (1996, Table 4) segment parameters as a table: the one reader of ``de_leva_1996.csv`` (the shared
anthropometry folder, :func:`pip_kinematics.core.paths.anthropometry_csv`). The physics builds its body masses from
it (``pip_physics.core.anthropometry``); the training's body-proportion augmentation its segment lengths
(:mod:`pip_kinematics.core.data.body_variants`)."""
from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

__all__ = ["SegmentRow", "load_de_leva", "default_table_path", "ANTHROPOMETRY_ENV", "REFERENCE_STATURE_M"]

#: Statures of de Leva's reference subjects (m), the table's header: segment length / stature is a proportion.
REFERENCE_STATURE_M = {"male": 1.741, "female": 1.735}

#: Environment variable that points at ``de_leva_1996.csv`` (overrides the default location).
ANTHROPOMETRY_ENV = "PIP_ANTHROPOMETRY_CSV"
_TABLE_NAME = "de_leva_1996.csv"


@dataclass(frozen=True)
class SegmentRow:
    """One row of de Leva's Table 4 (all percentages converted to fractions)."""

    sex: str
    segment: str
    endpoints: str
    length_m: float       # reference subject's segment length (m); used only for ratios between segments
    mass_fraction: float  # of body mass
    com_fraction: float   # of segment length, from the first-named endpoint
    r_sag: float          # radius of gyration about the sagittal (antero-posterior) axis, fraction of length
    r_trans: float        # about the transverse (left-right) axis
    r_long: float         # about the longitudinal (segment) axis


def default_table_path() -> Path:
    """``$PIP_ANTHROPOMETRY_CSV`` if set, else the shared data folder's table
    (:func:`pip_kinematics.core.paths.anthropometry_csv`: ``$PIP_SHARED_DIR`` or ``<checkout>/../shared``)."""
    from pip_kinematics.core.paths import anthropometry_csv

    env = os.environ.get(ANTHROPOMETRY_ENV)
    return Path(env) if env else anthropometry_csv()


def load_de_leva(sex: str = "male", path: str | os.PathLike | None = None) -> dict[str, SegmentRow]:
    """Rows of de Leva's table for ``sex`` keyed by segment name. Raises FileNotFoundError / ValueError."""
    if sex not in ("male", "female"):
        raise ValueError(f"sex must be 'male' or 'female', got {sex!r}")
    p = Path(path) if path is not None else default_table_path()
    if not p.is_file():
        raise FileNotFoundError(
            f"anthropometry table not found at {p}; set {ANTHROPOMETRY_ENV} to the path of {_TABLE_NAME}")
    rows: dict[str, SegmentRow] = {}
    with open(p, newline="") as fh:
        lines = [ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#")]
    for r in csv.DictReader(lines):
        if r["sex"] != sex:
            continue
        rows[r["segment"]] = SegmentRow(
            sex=r["sex"], segment=r["segment"], endpoints=r["endpoints"], length_m=float(r["length_mm"]) / 1e3,
            mass_fraction=float(r["mass_pct"]) / 100, com_fraction=float(r["com_pct"]) / 100,
            r_sag=float(r["r_sag_pct"]) / 100, r_trans=float(r["r_trans_pct"]) / 100,
            r_long=float(r["r_long_pct"]) / 100)
    needed = ("head_alt", "trunk", "trunk_alt", "upper_trunk", "mid_trunk", "lower_trunk", "upper_arm", "forearm",
              "hand", "thigh", "shank_alt", "foot")
    missing = [n for n in needed if n not in rows]
    if missing:
        raise ValueError(f"anthropometry table {p} lacks {sex} rows {missing}")
    return rows
