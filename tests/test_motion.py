"""Motion styles: the drawn velocity, jerkiness and sleepiness are what the generated path shows."""

import math

import numpy as np
import pytest

from host.data import motion as M


def run(style, seconds=60.0, radius=10.0, seed=0, rate=100.0):
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    state = M.initial_state()
    xy = np.empty((n, 2))
    sleeping = np.empty(n, dtype=np.bool_)
    M.advance(state, style.velocity, style.jerkiness, style.sleepiness, 1 / rate, rng.random((n, 4)),
              np.full(72, radius), xy, sleeping)
    return xy, sleeping, state


def test_speed_and_heading_rate_follow_the_style():
    style = M.MotionStyle(velocity=6.0, jerkiness=2.0, sleepiness=0.0)
    xy, sleeping, state = run(style, radius=15.0)  # turning radius 3 mm: inside, no clamping at the edge
    step = np.diff(xy, axis=0)
    speed = np.linalg.norm(step, axis=1) * 100
    assert not sleeping.any()
    assert np.median(speed) == pytest.approx(6.0, rel=1e-6)
    heading = np.arctan2(step[:, 1], step[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(heading)))) * 100
    assert turn.max() <= 2.0 * 1.001
    assert turn.max() > 1.9  # the limit is reached: it is what shapes the path
    assert state[M.S_SWITCHES] > 3  # targets were reached and replaced
    assert np.all(np.linalg.norm(xy, axis=1) <= 15.0 + 1e-9)


def test_sleepiness_sets_the_pause_rate():
    quiet = run(M.MotionStyle(3.0, 5.0, 0.0), seconds=200)[1]
    sleepy = run(M.MotionStyle(3.0, 5.0, 0.4), seconds=200)[1]
    assert quiet.sum() == 0
    starts = np.sum(np.diff(sleepy.astype(int)) == 1)
    moving_seconds = np.sum(~sleepy) / 100
    assert starts / moving_seconds == pytest.approx(0.4, rel=0.35)
    lengths = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], sleepy.astype(int), [0]]))))[::2] / 100
    assert lengths.min() >= M.PAUSE_MIN - 0.011 and lengths.max() <= M.PAUSE_MAX + 0.011


def test_drawn_styles_fit_the_region():
    rng = np.random.default_rng(3)
    for _ in range(200):
        s = M.draw_style(rng, region_radius=8.0)
        assert 0.5 <= s.velocity <= 15.0
        assert 0.0 <= s.sleepiness <= 0.5
        assert s.velocity / s.jerkiness <= M.TURN_FILL * 8.0 + 1e-9  # turning circle inside the region
        assert math.isfinite(s.jerkiness)
