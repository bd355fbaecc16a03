"""Constant-curvature forward kinematics and its generalized forces, checked against closed forms and numerical gradients."""

import numpy as np
import pytest

from host.sim import kernel as K


def fk(b, h=0.033, stage=0.0, trig=None):
    """h: one sub-segment length for all, or one each (a segmented backbone shortens segment by segment); trig:
    where the bends' angles, sines and cosines go (_generalized reads them)."""
    ns = len(b)
    origins = np.zeros((ns + 1, 3))
    rots = np.zeros((ns + 1, 3, 3))
    trig = np.zeros((ns, 3)) if trig is None else trig
    K._fk(np.asarray(b, float), np.broadcast_to(np.asarray(h, float), (ns,)).copy(), ns, stage, origins, rots, trig)
    return origins, rots


@pytest.mark.parametrize("theta", [1e-6, 0.3, np.pi / 2])
@pytest.mark.parametrize("phi", [0.0, 2.0])
def test_equal_bends_lie_on_one_circular_arc(theta, phi):
    h, ns = 0.033, 3
    b = np.tile([theta / ns * np.cos(phi), theta / ns * np.sin(phi)], (ns, 1))
    origins, rots = fk(b, h)
    radius = ns * h / theta
    lateral = radius * (1 - np.cos(theta))
    np.testing.assert_allclose(origins[-1], [lateral * np.cos(phi), lateral * np.sin(phi), radius * np.sin(theta)],
                               atol=1e-9)
    # the tip frame is rotated by theta: its axis points along the arc's tangent
    np.testing.assert_allclose(rots[-1][:, 2], [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)],
                               atol=1e-9)
    for r in rots:
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_stage_moves_the_whole_robot():
    b = np.array([[0.1, 0.0], [0.0, 0.2], [0.05, 0.05]])
    o0, _ = fk(b)
    o1, _ = fk(b, stage=0.02)
    np.testing.assert_allclose(o1 - o0, np.tile([0, 0, 0.02], (4, 1)), atol=1e-15)


@pytest.mark.parametrize("h", [0.033, (0.033, 0.0329, 0.066, 0.0655)], ids=["equal", "two-segments"])
def test_generalized_forces_are_the_gradient_of_work(h):
    # a force field on the disks does work W(b) = sum F_k . x_k(b); its gradient is the exact generalized force
    rng = np.random.default_rng(0)
    ns = 3 if np.isscalar(h) else len(h)
    hs = np.broadcast_to(np.asarray(h, float), (ns,)).copy()
    forces = np.zeros((ns + 1, 3))
    forces[1:] = rng.normal(0, 1.0, (ns, 3))
    for b in [rng.uniform(-0.6, 0.6, (ns, 2)) for _ in range(5)] + [np.full((ns, 2), 3e-4)]:  # last: series branch
        trig = np.zeros((ns, 3))
        origins, rots = fk(b, h, trig=trig)
        q = np.zeros((ns, 2))
        K._generalized(b, origins, rots, forces, hs, ns, q, trig)
        grad = np.zeros((ns, 2))
        eps = 1e-6
        for j in range(ns):
            for a in range(2):
                bp, bm = b.copy(), b.copy()
                bp[j, a] += eps
                bm[j, a] -= eps
                grad[j, a] = (np.sum(forces * fk(bp, h)[0]) - np.sum(forces * fk(bm, h)[0])) / (2 * eps)
        np.testing.assert_allclose(q, grad, rtol=1e-6, atol=1e-9 * np.max(np.abs(grad)))
