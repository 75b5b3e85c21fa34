"""Other people's bodies for training: seeded draws of stature and segment proportions (docs/kinematics.md#augmentation).

A body variant is a :class:`~pip_kinematics.core.body.skeleton.Skeleton` with a ``segment_scale``: the take's motion
(local joint rotations) is played on it, its virtual IMUs are synthesised from that body, and the training labels
stay those of OUR skeleton (:func:`pip_kinematics.core.data.synthesis.with_body`), since the networks must
output our skeleton whoever wears the sensors.

The draw (:func:`draw_body`):

* stature ``h`` uniform in [1.50, 1.95] m (the issue's range; the uniform scale of our skeleton);
* a sex blend ``w`` uniform in [0, 1]: each bone group's proportion (segment length / stature, de Leva 1996
  Table 4, :mod:`pip_kinematics.core.body.anthropometry`) interpolated between the male (w = 0) and the female
  (w = 1) reference subjects, relative to the male one, which our skeleton's proportions stand for. The table's
  biggest difference is the thigh (hip joint centre -> knee: 24.3 % of stature for males, 21.2 % for females);
* an individual factor per group, ``exp(N(0, sd))`` clipped at 2 sd, sd = ``INDIVIDUAL_SD`` (3 %) for the long
  bones and the trunk, ``WIDTH_SD`` (5 %) for the hip and shoulder widths, which the table does not give. These
  spreads are assumptions of the order of the between-subject variation of stature-normalised segment lengths;
  they are not fitted to a population.

Rows used per group (:data:`GROUP_ROWS`): thigh, shank_alt (knee -> ankle joint centre), trunk (mid hip ->
suprasternale; scales the spine and the neck), head_alt (vertex -> C7), upper_arm, forearm, hand.
"""
from __future__ import annotations

import os
from functools import lru_cache

import numpy as np

from pip_kinematics.core.body.anthropometry import REFERENCE_STATURE_M, load_de_leva
from pip_kinematics.core.body.skeleton import SEGMENT_GROUPS, Skeleton

__all__ = ["GROUP_ROWS", "HEIGHT_RANGE_M", "INDIVIDUAL_SD", "WIDTH_SD", "sex_proportions", "draw_body"]

#: de Leva row of each bone group with a tabulated length; the other groups get the individual factor only.
GROUP_ROWS = {"thigh": "thigh", "shank": "shank_alt", "trunk": "trunk", "head": "head_alt",
              "upper_arm": "upper_arm", "forearm": "forearm", "hand": "hand"}
HEIGHT_RANGE_M = (1.50, 1.95)
INDIVIDUAL_SD = 0.03
WIDTH_SD = 0.05


@lru_cache(maxsize=4)
def sex_proportions(path: str | os.PathLike | None = None) -> dict[str, float]:
    """Female / male proportion (segment length / stature) per bone group of :data:`GROUP_ROWS` (the table is read
    once per path and process; do not modify the returned dict)."""
    male, female = load_de_leva("male", path), load_de_leva("female", path)
    return {g: (female[r].length_m / REFERENCE_STATURE_M["female"]) / (male[r].length_m / REFERENCE_STATURE_M["male"])
            for g, r in GROUP_ROWS.items()}


def draw_body(rng: np.random.Generator, female_over_male: dict[str, float]) -> tuple[Skeleton, dict]:
    """One body variant (module docstring) from ``rng``, given :func:`sex_proportions`. Returns the skeleton and the
    draw as plain data (for the cache index): ``height_m``, ``sex_blend``, ``segment_scale`` {group: factor}."""
    height = float(rng.uniform(*HEIGHT_RANGE_M))
    blend = float(rng.uniform())
    scale = {}
    for group in SEGMENT_GROUPS:
        sd = INDIVIDUAL_SD if group in GROUP_ROWS else WIDTH_SD
        individual = float(np.exp(np.clip(rng.normal(0.0, sd), -2 * sd, 2 * sd)))
        sex = 1.0 + blend * (female_over_male[group] - 1.0) if group in GROUP_ROWS else 1.0
        scale[group] = round(sex * individual, 6)
    skeleton = Skeleton(round(height, 6), tuple(sorted(scale.items())))
    return skeleton, {"height_m": skeleton.height_m, "sex_blend": round(blend, 6), "segment_scale": scale}
