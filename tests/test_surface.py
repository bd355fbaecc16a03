"""The (x, y, c) map of cable space, the LOESS surface and tension-band checks."""

import math

import numpy as np
import pytest

from host.data.surface import (XYC, BandError, TensionBand, TensionSurface, cables_to_xyc, loess_fit_predict,
                          xyc_to_cables)


def test_xyc_matrix_is_the_papers():
    # one unit of a cable moves (x, y) one unit toward that cable; c is the total take-up
    np.testing.assert_allclose(cables_to_xyc(np.eye(3)), XYC.T)
    for i in range(3):
        xy = cables_to_xyc(np.eye(3)[i])[:2]
        assert np.linalg.norm(xy) == pytest.approx(1.0)
    assert cables_to_xyc([1, 0, 0])[:2] == pytest.approx([0.0, 1.0])  # cable 1 points along +y
    assert cables_to_xyc([2, 2, 2]) == pytest.approx([0.0, 0.0, 6.0])


def test_xyc_round_trip():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 3))
    np.testing.assert_allclose(xyc_to_cables(cables_to_xyc(q)), q, atol=1e-12)


def test_loess_reproduces_a_smooth_surface():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-5, 5, (150, 2))
    f = lambda p: 0.05 * p[:, 0] ** 2 + 0.3 * p[:, 1] + 2.0  # noqa: E731
    z = f(xy) + rng.normal(0, 0.05, len(xy))
    new = rng.uniform(-4, 4, (200, 2))
    assert np.max(np.abs(loess_fit_predict(xy, z, new) - f(new))) < 0.1


def test_surface_fit_lookup_and_region():
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    pts = [[0.0, 0.0, 1.0, 1.0]]
    for r in (2.0, 4.0, 6.0):
        for a in angles:
            x, y = r * math.cos(a), r * math.sin(a)
            pts.append([x, y, 1.0 + 0.1 * (x * x + y * y), 1.0])
    for a in angles:  # the ring outside the band
        pts.append([8 * math.cos(a), 8 * math.sin(a), 0.0, 0.0])
    surface = TensionSurface.fit(np.array(pts))
    assert surface.c_at([[3.0, 0.0]])[0] == pytest.approx(1.9, abs=0.05)
    assert surface.region_radius == pytest.approx(6.0)
    back = TensionSurface.from_dict(surface.to_dict())
    np.testing.assert_array_equal(back.c_at([[1.0, -2.0]]), surface.c_at([[1.0, -2.0]]))


@pytest.mark.parametrize("low, high, fragment", [
    (30, 20, "below its high end"), (-1, 20, "negative"), (5, 80, "safe force"), (10, 12, "narrower"),
    (float("nan"), 20, "finite"),
])
def test_impossible_bands(low, high, fragment):
    with pytest.raises(BandError, match=fragment):
        TensionBand(low, high).validate(65.0)


def test_too_few_good_poses_is_a_band_error():
    with pytest.raises(BandError, match="too tight"):
        TensionSurface.fit(np.array([[0, 0, 0, 1.0], [1, 0, 0, 0.0]]))
