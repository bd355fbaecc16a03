"""The region of cable space a model was trained on: a polytope with fixed face directions, from the recorded commands.

A model is only trusted where its training data went. The region is a discrete oriented polytope (k-DOP): lower and
upper bounds on a fixed set of integer projections of the three cable commands. Seven directions cover what the
deadband controller can do: each cable alone (e1, e2, e3), each pair in opposition (e1-e2, e2-e3, e3-e1) and the
common take-up (e1+e2+e3). Integer directions make the firmware's test exact (host/fixedpoint.region_violation is its
specification); a k-DOP is the tightest convex set such a test can check in a few dozen instructions.
"""

from __future__ import annotations

import numpy as np

# each row is one face direction; a pose q (nm) is inside when lo <= DIRECTIONS @ q <= hi for every row
DIRECTIONS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1],
                       [1, -1, 0], [0, 1, -1], [-1, 0, 1],
                       [1, 1, 1]], dtype=np.int64)
FACES = len(DIRECTIONS)
FACE_NAMES = ("cable 1", "cable 2", "cable 3", "cable 1 - cable 2", "cable 2 - cable 3", "cable 3 - cable 1",
              "common take-up")
COVERAGE_QUANTILE = 0.0005  # the bounds leave out this fraction of the data on each side: stray samples are not coverage
UNBOUNDED = (-(2 ** 31), 2 ** 31 - 1)  # the region of a model that carries none: every pose


class RegionError(ValueError):
    """A region that is malformed or cannot be computed."""


def from_commands(commands_mm: np.ndarray, quantile: float = COVERAGE_QUANTILE) -> dict:
    """The region covered by (n, 3) cable commands in mm, as stored in recordings, model files and weight blobs."""
    q = np.asarray(commands_mm, float)
    q = q[np.all(np.isfinite(q), axis=1)]
    if len(q) == 0:
        raise RegionError("no commands to compute a region from")
    proj = q @ DIRECTIONS.T.astype(float)
    lo = np.quantile(proj, quantile, axis=0)
    hi = np.quantile(proj, 1.0 - quantile, axis=0)
    return {"directions": DIRECTIONS.tolist(), "lo_nm": [int(np.ceil(v * 1e6)) for v in lo],
            "hi_nm": [int(np.floor(v * 1e6)) for v in hi], "quantile": quantile, "points": int(len(q))}


def bounds_nm(region: dict | None) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) int64 arrays of FACES bounds in nm; a missing region is unbounded."""
    if region is None:
        return np.full(FACES, UNBOUNDED[0], np.int64), np.full(FACES, UNBOUNDED[1], np.int64)
    if region.get("directions") != DIRECTIONS.tolist():
        raise RegionError("the region's face directions are not this version's; recompute it from the recording")
    lo, hi = np.asarray(region["lo_nm"], np.int64), np.asarray(region["hi_nm"], np.int64)
    if lo.shape != (FACES,) or hi.shape != (FACES,) or np.any(lo > hi):
        raise RegionError("the region's bounds are malformed (each face needs lo <= hi)")
    return lo, hi


def violations_mm(region: dict | None, cables_mm: np.ndarray) -> np.ndarray:
    """(n, FACES) how far (mm, >= 0) each pose lies outside each face; all zero inside."""
    lo, hi = bounds_nm(region)
    proj = np.atleast_2d(np.asarray(cables_mm, float)) @ DIRECTIONS.T.astype(float) * 1e6
    return np.maximum(0.0, np.maximum(lo - proj, proj - hi)) / 1e6


def describe_outside(region: dict | None, cables_mm, what: str = "the pose") -> str | None:
    """One line naming the worst face a pose leaves the region by, or None when it is inside."""
    v = violations_mm(region, np.asarray(cables_mm, float).reshape(1, 3))[0]
    if not np.any(v > 0):
        return None
    k = int(np.argmax(v))
    pose = ", ".join(f"{c:.2f}" for c in np.asarray(cables_mm, float).reshape(3))
    return (f"{what} ({pose}) mm lies {v[k]:.2f} mm outside the model's training region along {FACE_NAMES[k]}; "
            "the controller will not move there")
