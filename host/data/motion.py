"""Paper Sec. V-C's motion styles in (x, y): velocity, jerkiness (max heading rate) and sleepiness (random pauses)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit

# motion state vector layout
S_X, S_Y, S_HEADING, S_TX, S_TY, S_SLEEP_LEFT, S_TARGET_AGE, S_SWITCHES, N_STATE = range(9)
TARGET_RADIUS = 0.5  # mm: a target counts as reached inside this radius
TARGET_TIMEOUT = 8.0  # s: give up on a target not reached by then
TARGET_FILL = 0.6  # targets lie within this fraction of the explored radius
TURN_FILL = 0.2  # the turning circle's radius v/J is at most this fraction of it, so paths stay inside
PAUSE_MIN, PAUSE_MAX = 0.2, 1.5  # s, length of a sudden pause


@dataclass(frozen=True)
class MotionStyle:
    """One 20 s segment's parameters."""

    velocity: float  # mm/s in (x, y)
    jerkiness: float  # rad/s, the largest rate of change of the heading
    sleepiness: float  # pauses per second of motion

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class StyleRanges:
    velocity: tuple[float, float] = (0.5, 15.0)  # mm/s, log-uniform
    jerkiness: tuple[float, float] = (0.3, 20.0)  # rad/s, log-uniform
    sleepiness: tuple[float, float] = (0.0, 0.5)  # 1/s, uniform


def draw_style(rng: np.random.Generator, region_radius: float, ranges: StyleRanges = StyleRanges()) -> MotionStyle:
    """Random style; jerkiness is kept high enough that the turning circle v/J fits in the region."""
    v = math.exp(rng.uniform(math.log(ranges.velocity[0]), math.log(ranges.velocity[1])))
    j_low = max(ranges.jerkiness[0], v / (TURN_FILL * max(region_radius, 1e-6)))
    j_high = max(ranges.jerkiness[1], j_low)
    j = math.exp(rng.uniform(math.log(j_low), math.log(j_high)))
    s = rng.uniform(*ranges.sleepiness)
    return MotionStyle(v, j, s)


@njit(cache=True)
def _region(radius_bins, angle):
    bins = radius_bins.shape[0]
    a = angle % (2.0 * math.pi)
    return radius_bins[int(a / (2.0 * math.pi) * bins) % bins]


@njit(cache=True)
def _new_target(state, radius_bins, u_angle, u_radius):
    angle = 2.0 * math.pi * u_angle
    r = TARGET_FILL * _region(radius_bins, angle) * math.sqrt(u_radius)
    state[S_TX] = r * math.cos(angle)
    state[S_TY] = r * math.sin(angle)
    state[S_TARGET_AGE] = 0.0
    state[S_SWITCHES] += 1.0


@njit(cache=True)
def advance(state, velocity, jerkiness, sleepiness, dt, uniforms, radius_bins, out_xy, out_sleep):
    """Move n ticks: steer toward the target with the heading rate limited to `jerkiness`, pause at random."""
    n = uniforms.shape[0]
    for k in range(n):
        moving = True
        if state[S_SLEEP_LEFT] > 0.0:
            state[S_SLEEP_LEFT] -= dt
            moving = False
        elif uniforms[k, 0] < sleepiness * dt:
            state[S_SLEEP_LEFT] = PAUSE_MIN + (PAUSE_MAX - PAUSE_MIN) * uniforms[k, 1] - dt
            moving = False
        if moving:
            dx = state[S_TX] - state[S_X]
            dy = state[S_TY] - state[S_Y]
            dist = math.sqrt(dx * dx + dy * dy)
            turn = math.atan2(dy, dx) - state[S_HEADING]
            turn = (turn + math.pi) % (2.0 * math.pi) - math.pi
            limit = jerkiness * dt
            turn = min(max(turn, -limit), limit)
            state[S_HEADING] += turn
            step = velocity * dt
            state[S_X] += step * math.cos(state[S_HEADING])
            state[S_Y] += step * math.sin(state[S_HEADING])
            r = math.sqrt(state[S_X] ** 2 + state[S_Y] ** 2)
            bound = _region(radius_bins, math.atan2(state[S_Y], state[S_X]))
            if r > bound:  # stay inside the explored region
                state[S_X] *= bound / r
                state[S_Y] *= bound / r
            state[S_TARGET_AGE] += dt
            if dist < TARGET_RADIUS or state[S_TARGET_AGE] > TARGET_TIMEOUT:
                _new_target(state, radius_bins, uniforms[k, 2], uniforms[k, 3])
        out_xy[k, 0] = state[S_X]
        out_xy[k, 1] = state[S_Y]
        out_sleep[k] = not moving


def initial_state() -> np.ndarray:
    state = np.zeros(N_STATE)
    return state


def retreat(state: np.ndarray, fraction: float = 0.3) -> None:
    """Back off: aim at a point nearer the centre, straight away."""
    state[S_TX] = fraction * state[S_X]
    state[S_TY] = fraction * state[S_Y]
    state[S_TARGET_AGE] = 0.0
