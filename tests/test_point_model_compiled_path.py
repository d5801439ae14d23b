"""The compiled Gauss–Helmert path of the point models (a model's ``ConstraintKernel`` with the
passes of ``engine.gauss_helmert_kernels``) against the generic path, the reference: the same
estimate, both covariances, fitted points, every diagnostic column, the variance factor, the
iteration history and the linearity check, on circles and ellipses with isotropic, weighted
and correlated point covariances (and held-fixed points). The compiled path's linearity
check uses closed-form second derivatives (checked here against central differences of the
independently tested Jacobians), the generic path central differences: the two agree to the
differences' rounding level (≈ 1e-9 relative)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.covariance import build_covariance
from engine.groups import Groups
from engine.linearity_kernels import bias_rhs, bias_rhs_scalar
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D
from engine.models.circle2d_kernels import radial_second, radial_values
from engine.models.ellipse2d import Ellipse2D, fit_ellipse
from engine.models.ellipse2d_kernels import ellipse_second, ellipse_values
from tests.test_point_model_kernels import _bias_rhs_batched, _spd

RTOL = 1e-12


class _GenericCircle(Circle2D):
    def kernel(self):
        return None


class _GenericEllipse(Ellipse2D):
    def kernel(self):
        return None


def _points(kind: str, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 2 * np.pi if kind == "circle" else 4.0, n)
    if kind == "circle":
        P = np.column_stack([2 + 5 * np.cos(t), -1 + 5 * np.sin(t)])
    else:
        a, b, th = 4.0, 2.0, 0.3
        P = np.column_stack([1 + a * np.cos(t) * np.cos(th) - b * np.sin(t) * np.sin(th),
                             2 + a * np.cos(t) * np.sin(th) + b * np.sin(t) * np.cos(th)])
    return P + rng.normal(0, 0.05, P.shape)


def _covariance(case: str, n: int, seed: int):
    rng = np.random.default_rng(seed + 100)
    g = Groups.uniform(n, 2)
    if case == "isotropic":
        return build_covariance(2 * n, g, sigma=0.05)
    if case == "weighted":
        return build_covariance(2 * n, g, sigmas=rng.uniform(0.02, 0.1, 2 * n))
    blocks = []
    for i in range(n):
        s = rng.uniform(0.02, 0.08, 2)
        r = rng.uniform(-0.8, 0.8)
        C = np.array([[s[0] ** 2, r * s[0] * s[1]], [r * s[0] * s[1], s[1] ** 2]])
        if case == "fixed" and i % 7 == 3:
            C = np.zeros((2, 2))
            C[0, 0] = s[0] ** 2                       # held fixed across: singular Σ_i
        blocks.append(C)
    return build_covariance(2 * n, g, blocks=blocks, allow_singular=case == "fixed")


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * scale, err_msg=what)


def _compare(fast, ref):
    _close(fast.values, ref.values, "values")
    _close(fast.covariance_theoretical, ref.covariance_theoretical, "theoretical covariance")
    _close(fast.covariance_empirical, ref.covariance_empirical, "empirical covariance")
    _close(fast.fitted, ref.fitted, "fitted")
    _close(fast.residuals, ref.residuals, "residuals")
    vf, vr = fast.variance_factor, ref.variance_factor
    _close([vf.estimate, vf.omega], [vr.estimate, vr.omega], "variance factor")
    assert vf.redundancy == vr.redundancy
    assert vf.test.accepted == vr.test.accepted
    df, dr = fast.diagnostics, ref.diagnostics
    for name in ("residual", "redundancy", "redundancy_min", "test_statistic", "p_value",
                 "estimated_error", "mdb", "sensitivity"):
        _close(getattr(df, name), getattr(dr, name), name)
    np.testing.assert_array_equal(df.outlier, dr.outlier)
    np.testing.assert_array_equal(df.available, dr.available)
    assert fast.summary.verdict == ref.summary.verdict
    assert fast.convergence.iterations == ref.convergence.iterations
    for hf, hr in zip(fast.convergence.history, ref.convergence.history, strict=True):
        assert hf["step"] == hr["step"] and hf["step_length"] == hr["step_length"]
        np.testing.assert_allclose(hf["omega"], hr["omega"], rtol=1e-10)
    lf, lr = fast.summary.linearity, ref.summary.linearity
    assert lf.acceptable == lr.acceptable
    # closed-form second derivatives against the reference's central differences (steps of
    # 1e-3 σ: rounding errors of ≈ 1e-9 relative in the differences)
    np.testing.assert_allclose(lf.value, lr.value, rtol=1e-8)
    np.testing.assert_allclose(lf.bias, lr.bias, rtol=1e-8,
                               atol=1e-8 * np.abs(lr.bias).max())
    for name, block in ref.geometry.blocks.items():
        other = fast.geometry.blocks[name]
        _close(other.covariance, block.covariance, name)
        _close(other.covariance_empirical, block.covariance_empirical, name)


@pytest.mark.parametrize("case", ["isotropic", "weighted", "correlated", "fixed"])
@pytest.mark.parametrize("n", [12, 200])
def test_circle_compiled_path_equals_the_generic_path(case, n):
    P, seed = _points("circle", n, n), n
    cov = _covariance(case, n, seed)
    _compare(fit_point_model(Circle2D(), P, cov), fit_point_model(_GenericCircle(), P, cov))


@pytest.mark.parametrize("case", ["isotropic", "weighted", "correlated", "fixed"])
@pytest.mark.parametrize("n", [15, 200])
def test_ellipse_compiled_path_equals_the_generic_path(case, n, monkeypatch):
    P, seed = _points("ellipse", n, n), n
    cov = _covariance(case, n, seed)
    fast = fit_ellipse(P, cov)
    import engine.models.ellipse2d as e2d
    monkeypatch.setattr(e2d, "Ellipse2D", _GenericEllipse)
    ref = fit_ellipse(P, cov)
    _compare(fast, ref)


def test_kernels_equal_the_models_callables():
    """The kernels' g, ∂g/∂x, ∂g/∂y are the models' constraint and Jacobians."""
    rng = np.random.default_rng(3)
    Y = rng.normal(size=(30, 2)) * 3
    for model, values, x in ((Circle2D(), radial_values, np.array([0.3, -0.2, 2.0])),
                             (Ellipse2D(), ellipse_values,
                              np.array([0.3, -0.2, 2.0, 0.4, -0.3]))):
        g, A, B = values(x, Y)
        _close(g, model.constraint(x, Y)[:, 0], "g")
        _close(A, model.jacobian_x(x, Y)[:, 0], "∂g/∂x")
        _close(B, model.jacobian_y(x, Y)[:, 0], "∂g/∂y")


def test_warm_up_compiles_the_compiled_path():
    """After the warm-up (``app.warmup`` calls these) circle and ellipse fits, also with
    correlated covariances and held-fixed points, add no signature to the compiled path."""
    from engine import gauss_helmert_kernels as ghk
    from engine import linearity_kernels
    from engine.models import circle2d_kernels, ellipse2d_kernels
    for module in (ghk, linearity_kernels, circle2d_kernels, ellipse2d_kernels):
        module.warm_up()
    kernels = (ghk.scalar_contradictions, ghk.scalar_whiten, ghk.scalar_update,
               ghk.scalar_projection, ghk.observation_change, ghk.first_non_finite,
               ghk.step_ratio, radial_values, radial_second, ellipse_values, ellipse_second,
               bias_rhs_scalar)
    before = [len(k.signatures) for k in kernels]
    assert all(before)
    for case in ("isotropic", "fixed"):
        fit_point_model(Circle2D(), _points("circle", 12, 1), _covariance(case, 12, 1))
        fit_ellipse(_points("ellipse", 15, 2), _covariance(case, 15, 2))
    fit_point_model(Circle2D(), np.asfortranarray(_points("circle", 12, 1)), sigma=0.05)
    assert [len(k.signatures) for k in kernels] == before


@pytest.mark.parametrize("values, second, x", [
    (radial_values, radial_second, np.array([0.4, -0.7, 2.5])),
    (ellipse_values, ellipse_second, np.array([0.4, -0.7, 2.5, 0.6, -0.3])),
    (ellipse_values, ellipse_second, np.array([0.4, -0.7, 2.5, 0.0, 0.0]))])   # a circle
def test_second_derivatives_match_central_differences(values, second, x):
    """g_xx, g_xy, g_yy against central differences of the (independently tested, see
    tests/test_point_model_kernels.py) Jacobians A = ∂g/∂x, B = ∂g/∂p: symmetric, and equal
    to the differences to their truncation and rounding level (h = 1e-6: ≈ 1e-9)."""
    rng = np.random.default_rng(8)
    Y = rng.normal(size=(25, 2)) * 3
    gxx, gxy, gyy = second(x, Y)
    np.testing.assert_allclose(gxx, np.swapaxes(gxx, 2, 3), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gyy, np.swapaxes(gyy, 2, 3), rtol=1e-12, atol=1e-12)
    h, k = 1e-6, x.size
    for m in range(k):
        e = np.zeros(k)
        e[m] = h
        (_, Ah, Bh), (_, Al, Bl) = values(x + e, Y), values(x - e, Y)
        np.testing.assert_allclose(gxx[:, 0, :, m], (Ah - Al) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(gxy[:, 0, m, :], (Bh - Bl) / (2 * h), atol=1e-8)
    for n in range(2):
        e = np.zeros(2)
        e[n] = h
        (_, _, Bh), (_, _, Bl) = values(x, Y + e), values(x, Y - e)
        np.testing.assert_allclose(gyy[:, 0, :, n], (Bh - Bl) / (2 * h), atol=1e-8)


def test_circle_second_derivatives_closed_form():
    """At one point the circle's g_pp = (I − u uᵀ)/ρ, g_cp = −g_pp, nothing along r."""
    Y = np.array([[3.0, 1.0]])
    x = np.array([0.5, -1.0, 2.0])
    gxx, gxy, gyy = radial_second(x, Y)
    d = Y[0] - x[:2]
    rho = np.hypot(*d)
    u = d / rho
    Pm = (np.eye(2) - np.outer(u, u)) / rho
    np.testing.assert_allclose(gyy[0, 0], Pm, rtol=1e-14)
    np.testing.assert_allclose(gxy[0, 0, :2], -Pm, rtol=1e-14)
    np.testing.assert_allclose(gxx[0, 0, :2, :2], Pm, rtol=1e-14)
    assert not gxx[0, 0, 2].any() and not gxy[0, 0, 2].any()


@pytest.mark.parametrize("n, k, d, exact_inverse", [(40, 3, 2, True), (7, 5, 2, True),
                                                    (5, 4, 3, True), (9, 3, 2, False)])
def test_scalar_bias_kernel_matches_the_batched_products(n, k, d, exact_inverse):
    """The c = 1 bias pass (products written out) against the batched products and the
    general kernel, also for an M that is not (B Σ Bᵀ)⁻¹ (the algebra does not use it)."""
    rng = np.random.default_rng(n + k + d)
    A, B = rng.normal(size=(n, 1, k)), rng.normal(size=(n, 1, d))
    S = _spd(rng, n, d)
    M = np.linalg.inv(B @ S @ np.swapaxes(B, 1, 2)) if exact_inverse else \
        rng.uniform(0.5, 2.0, (n, 1, 1))
    gxx, gxy, gyy = (rng.normal(size=(n, 1, *s)) for s in ((k, k), (k, d), (d, d)))
    args = (A, B, M, S, gxx, gxy, gyy, _spd(rng, 1, k)[0])
    expected = _bias_rhs_batched(*args)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(bias_rhs_scalar(*args), expected, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(bias_rhs_scalar(*args), bias_rhs(*args), rtol=1e-12,
                               atol=1e-12 * scale)


@pytest.mark.parametrize("bad, what", [(0, "constraint"), (1, "Jacobian of the constraint"),
                                       (2, "Jacobian of the constraint")])
def test_kernel_path_names_non_finite_values_as_the_generic_path(bad, what):
    """A kernel returning a non-finite g, ∂g/∂y or ∂g/∂x is a NonFiniteResult naming it (the
    generic path's error); in the step-length projection it only shortens the step."""
    from engine.errors import NonFiniteResult
    from engine.gauss_helmert import PreparedBlock
    from engine.manifolds import ParameterSpace
    from engine.observation_block import ConstraintKernel, ObservationBlock

    def values(x, Y):
        out = list(radial_values(x, Y))
        out[(0, 2, 1)[bad]][3] = np.nan
        return tuple(out)

    m = Circle2D()
    P = _points("circle", 12, 1)
    block = ObservationBlock(m.constraint, m.jacobian_x, m.jacobian_y, P,
                             _covariance("isotropic", 12, 1), ("points",),
                             ConstraintKernel(values))
    pb = PreparedBlock(block, ParameterSpace.euclidean_space(3))
    x = np.array([2.0, -1.0, 5.0])
    with pytest.raises(NonFiniteResult, match=f"^the {what} is not finite"):
        pb.linearise(x, pb.L.copy())
    assert (pb.projection(x, pb.L.copy()) is None) == (bad != 2)
