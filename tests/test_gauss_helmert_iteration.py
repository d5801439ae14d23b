"""The Gauss–Helmert iteration as an object (``GaussHelmertIteration``) and its typed
linearisation (``BlockLinearisation``): the linearisation against finite differences and its
definitions (Förstner ch. 7.5, (7.115)), the stepped iteration against an independent
orthogonal-distance circle fit (scipy least_squares), and ``ObservationBlock`` in its own
module without the former import cycle with ``engine.priors``."""

import ast
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from engine.assemble import parameter_names_for
from engine.covariance import ObservationCovariance
from engine.errors import NotConverged
from engine.gauss_helmert import GaussHelmertIteration, PreparedBlock, fit_gauss_helmert
from engine.manifolds import ParameterSpace
from engine.observation_block import ObservationBlock

ENGINE = Path(__file__).resolve().parents[1] / "engine"


def circle_block(P, sigma=0.01):
    def g(x, Y):
        return (np.hypot(*(Y - x[:2]).T) - x[2])[:, None]

    def gx(x, Y):
        d = Y - x[:2]
        r = np.hypot(*d.T)[:, None]
        return np.concatenate([-d / r, -np.ones((len(Y), 1))], axis=1)[:, None, :]

    def gy(x, Y):
        d = Y - x[:2]
        return (d / np.hypot(*d.T)[:, None])[:, None, :]

    cov = ObservationCovariance("diagonal", P.size, sigmas=np.full(P.size, sigma))
    return ObservationBlock(g, gx, gy, P, cov)


def noisy_circle(seed=3, n=12):
    rng = np.random.default_rng(seed)
    a = np.linspace(0, 1.5 * np.pi, n)
    return np.c_[2 + 5 * np.cos(a), -1 + 5 * np.sin(a)] + rng.normal(0, 0.01, (n, 2))


def test_block_linearisation_matches_its_definitions_and_finite_differences():
    P = noisy_circle()
    block = circle_block(P)
    space = ParameterSpace.euclidean_space(3)
    pb = PreparedBlock(block, space)
    x = np.array([2.1, -0.9, 4.9])
    Y = P + 0.003                         # fitted observations away from l
    lin = pb.linearise(x, Y)
    assert lin.c == 1
    g0 = block.constraint(x, Y)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = (block.constraint(x + e, Y) - block.constraint(x - e, Y)) / (2 * h)
        np.testing.assert_allclose(lin.Bx[:, :, j], fd, atol=1e-8)
    for k in range(2):
        E = np.zeros_like(Y)
        E[:, k] = h
        fd = (block.constraint(x, Y + E) - block.constraint(x, Y - E)) / (2 * h)
        np.testing.assert_allclose(lin.By[:, :, k], fd, atol=1e-8)
    B = lin.By
    np.testing.assert_allclose(lin.cg, -(g0 + np.einsum("icd,id->ic", B, P - Y)), atol=1e-15)
    np.testing.assert_allclose(lin.BS, B * 1e-4, rtol=1e-12)              # Σ = σ² I
    np.testing.assert_allclose(lin.Sgg, 1e-4 * B @ np.swapaxes(B, 1, 2), rtol=1e-12)
    np.testing.assert_allclose(lin.Lgg @ np.swapaxes(lin.Lgg, 1, 2), lin.Sgg, rtol=1e-12)


def test_stepped_iteration_reaches_the_orthogonal_distance_fit():
    P = noisy_circle()
    space = ParameterSpace.euclidean_space(3)
    it = GaussHelmertIteration([PreparedBlock(circle_block(P), space)], space,
                               np.array([1.5, -0.5, 4.0]), parameter_names_for(3, None))
    steps = 0
    while not (it.converged or it.stopped) and steps < 50:
        it.step()
        steps += 1
        assert len(it.history) == steps and it.history[-1]["iteration"] == steps
    assert it.converged and not it.stopped
    ref = least_squares(lambda q: np.hypot(*(P - q[:2]).T) - q[2], [1.5, -0.5, 4.0],
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(it.x, ref.x, rtol=0, atol=1e-9)
    # the fitted points lie on the circle, their residuals are the orthogonal ones
    np.testing.assert_allclose(np.hypot(*(it.Ys[0] - it.x[:2]).T), it.x[2], atol=1e-9)
    assert it.history[-1]["omega"] == pytest.approx(2 * ref.cost / 1e-4, rel=1e-6)
    b = circle_block(P)
    r = fit_gauss_helmert(b.constraint, b.jacobian_x, b.jacobian_y, [1.5, -0.5, 4.0], P,
                          covariance=b.covariance)
    np.testing.assert_allclose(r.values, ref.x, rtol=0, atol=1e-9)
    assert r.convergence.iterations == steps


def test_iteration_that_runs_out_reports_its_history():
    P = noisy_circle()
    b = circle_block(P)
    with pytest.raises(NotConverged) as exc:
        fit_gauss_helmert(b.constraint, b.jacobian_x, b.jacobian_y, [1.5, -0.5, 4.0], P,
                          covariance=b.covariance, max_iterations=1)
    assert len(exc.value.extra["history"]) == 1


def _imports(module: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(module.read_text())):
        if isinstance(node, ast.ImportFrom):
            names.add(("." * node.level) + (node.module or ""))
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


def test_priors_and_the_observation_block_do_not_import_the_gauss_helmert_model():
    assert not any("gauss_helmert" in m for m in _imports(ENGINE / "priors.py"))
    assert not any("gauss_helmert" in m or "priors" in m
                   for m in _imports(ENGINE / "observation_block.py"))
    import engine.gauss_helmert as gh
    assert gh.ObservationBlock is ObservationBlock        # the re-export older callers use
