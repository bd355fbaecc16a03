"""The region of cable space a model was trained on: a polytope with fixed face directions, from the recorded commands.

A model is only trusted where its training data went. The region is a discrete oriented polytope (k-DOP): lower and
upper bounds on a fixed set of integer projections of the cable commands. For three cables seven directions cover
what the deadband controller can do: each cable alone (e1, e2, e3), each pair in opposition (e1-e2, e2-e3, e3-e1)
and the common take-up (e1+e2+e3); directions(n) gives the same kinds of faces for any count. Integer directions
make the firmware's test exact (host/fixedpoint.region_violation is its
specification); a k-DOP is the tightest convex set such a test can check in a few dozen instructions.
"""

from __future__ import annotations

import numpy as np



def neighbour_pairs(cables: int) -> list[tuple[int, int]]:
    """Each cable with the next, cyclically (one pair for two cables, none for one): the pairs the region's
    opposition faces and the suite's two-cable moves are made of."""
    n = int(cables)
    return [] if n < 2 else [(0, 1)] if n == 2 else [(i, (i + 1) % n) for i in range(n)]


def directions(cables: int = 3) -> np.ndarray:
    """The face directions for `cables` cables, a row each: a pose q (nm) is inside when lo <= D @ q <= hi for every
    row. Each cable alone, each neighbour pair in opposition (cyclically; one pair for two cables) and the common
    take-up (not for one cable, where it is the cable itself). For three cables, the seven rows the firmware checks."""
    n = int(cables)
    rows = [np.eye(n, dtype=np.int64)[i] for i in range(n)]
    for i, j in neighbour_pairs(n):
        row = np.zeros(n, np.int64)
        row[j], row[i] = -1, 1  # e_i - e_j; the last pair reads e_n - e_1, as the firmware's "cable 3 - cable 1"
        rows.append(row)
    if n > 1:
        rows.append(np.ones(n, np.int64))
    return np.array(rows, dtype=np.int64)


def face_count(cables: int) -> int:
    """How many faces the region of `cables` cables has: the firmware guard's, the blob's and the protocol's count."""
    return len(directions(cables))


def face_names(cables: int = 3) -> tuple[str, ...]:
    """A name per row of directions(cables)."""
    names = []
    for row in directions(cables):
        plus, minus = np.flatnonzero(row > 0), np.flatnonzero(row < 0)
        if len(plus) == len(row) and len(row) > 1:
            names.append("common take-up")
        elif len(minus) == 0:
            names.append(f"cable {plus[0] + 1}")
        else:  # the pair as e_a - e_b, a the cable before b cyclically
            a, b = (plus[0], minus[0]) if (minus[0] - plus[0]) % len(row) == 1 else (minus[0], plus[0])
            names.append(f"cable {a + 1} - cable {b + 1}")
    return tuple(names)


# the single segment's three cables: the firmware's seven faces (its blob and protocol fields are sized by these)
DIRECTIONS = directions(3)
FACES = len(DIRECTIONS)
FACE_NAMES = face_names(3)
COVERAGE_QUANTILE = 0.0005  # the bounds leave out this fraction of the data on each side: stray samples are not coverage
UNBOUNDED = (-(2 ** 31), 2 ** 31 - 1)  # the region of a model that carries none: every pose


class RegionError(ValueError):
    """A region that is malformed or cannot be computed."""


def from_commands(commands_mm: np.ndarray, quantile: float = COVERAGE_QUANTILE) -> dict:
    """The region covered by (rows, cables) cable commands in mm, as stored in recordings, model files and weight
    blobs."""
    q = np.asarray(commands_mm, float)
    q = q[np.all(np.isfinite(q), axis=1)]
    if len(q) == 0:
        raise RegionError("no commands to compute a region from")
    faces = directions(q.shape[1])
    proj = q @ faces.T.astype(float)
    lo = np.quantile(proj, quantile, axis=0)
    hi = np.quantile(proj, 1.0 - quantile, axis=0)
    return {"directions": faces.tolist(), "lo_nm": [int(np.ceil(v * 1e6)) for v in lo],
            "hi_nm": [int(np.floor(v * 1e6)) for v in hi], "quantile": quantile, "points": int(len(q))}


def _cables_of(region: dict) -> int:
    """How many cables a region's face directions are written for (3 when they say nothing readable)."""
    rows = region.get("directions") or []
    return len(rows[0]) if rows and isinstance(rows[0], list) else 3


def bounds_nm(region: dict | None, cables: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) int64 arrays of a bound per face in nm; a missing region is unbounded (for `cables`, default 3)."""
    if region is None:
        faces = len(directions(cables or 3))
        return np.full(faces, UNBOUNDED[0], np.int64), np.full(faces, UNBOUNDED[1], np.int64)
    n = _cables_of(region)
    if cables is not None and n != cables:
        raise RegionError(f"the region is of {n} cable(s), the poses of {cables}")
    expected = directions(n)
    if region.get("directions") != expected.tolist():
        raise RegionError("the region's face directions are not this version's; recompute it from the recording")
    faces = len(expected)
    lo, hi = np.asarray(region["lo_nm"], np.int64), np.asarray(region["hi_nm"], np.int64)
    if lo.shape != (faces,) or hi.shape != (faces,) or np.any(lo > hi):
        raise RegionError("the region's bounds are malformed (each face needs lo <= hi)")
    return lo, hi


def violations_mm(region: dict | None, cables_mm: np.ndarray) -> np.ndarray:
    """(poses, faces) how far (mm, >= 0) each pose lies outside each face; all zero inside."""
    poses = np.atleast_2d(np.asarray(cables_mm, float))
    lo, hi = bounds_nm(region, poses.shape[1])
    proj = poses @ directions(poses.shape[1]).T.astype(float) * 1e6
    return np.maximum(0.0, np.maximum(lo - proj, proj - hi)) / 1e6


def describe_outside(region: dict | None, cables_mm, what: str = "the pose") -> str | None:
    """One line naming the worst face a pose leaves the region by, or None when it is inside."""
    pose_mm = np.asarray(cables_mm, float).reshape(-1)
    v = violations_mm(region, pose_mm.reshape(1, -1))[0]
    if not np.any(v > 0):
        return None
    k = int(np.argmax(v))
    pose = ", ".join(f"{c:.2f}" for c in pose_mm)
    return (f"{what} ({pose}) mm lies {v[k]:.2f} mm outside the model's training region along "
            f"{face_names(len(pose_mm))[k]}; "
            "the controller will not move there")
