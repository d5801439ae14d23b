"""Variance component estimation (issue 4, item 4; seed ch. 8): ``engine.variance_components``
and ``options.variance_components`` of /v1/adjust/linear, /v1/fit/expression and the catalog.

Oracles are independent dense numpy computations: the REML log-likelihood maximised by
scipy.optimize, the general update (8.5) f_j² = v̂ᵀWV_jWv̂ / tr(WV_jWΣ_v̂v̂) and the information
½ tr(P V_j P V_k) with N×N matrices; for the Gauss–Helmert paths the same in observation space
from the model's Jacobians (Σ_v̂v̂ = Σ Bᵀ(W_gg − W_gg X N⁻¹ Xᵀ W_gg) B Σ). Rates are checked by
Monte Carlo with fixed seeds and lenient exact binomial tests."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import optimize
from threadpoolctl import threadpool_limits

from app.main import create_app
from app.settings import Settings
from engine.covariance import build_covariance
from engine.errors import InvalidInput, NotConverged
from engine.groups import Groups
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D
from engine.problem import ExplicitProblem, ImplicitProblem, LinearProblem, PointProblem
from engine.variance_components import estimate_variance_components as vce
from tests.api import ok
from tests.montecarlo import binomial_test


@pytest.fixture(scope="module", autouse=True)
def _single_threaded_blas():
    """Many small fits and dense oracles: BLAS threads only add synchronisation cost here."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


# -- dense oracles ----------------------------------------------------------------------------
def dense_terms(A, l, V, theta):
    """Σ, W, v̂, Σ_v̂v̂ and P = W Σ_v̂v̂ W of l + v = A x with Σ = Σ_j θ_j V_j (dense)."""
    S = sum(t * Vj for t, Vj in zip(theta, V, strict=True))
    W = np.linalg.inv(S)
    Ninv = np.linalg.inv(A.T @ W @ A)
    x = Ninv @ A.T @ W @ l
    v = A @ x - l
    Svv = S - A @ Ninv @ A.T
    return S, W, v, Svv, W @ Svv @ W


def general_update(W, v, Svv, V):
    """Seed (8.5): f_j² = v̂ᵀWV_jWv̂ / tr(WV_jWΣ_v̂v̂)."""
    return np.array([(v @ W @ Vj @ W @ v) / np.trace(W @ Vj @ W @ Svv) for Vj in V])


def information(P, V):
    return np.array([[0.5 * np.trace(P @ Vj @ P @ Vk) for Vk in V] for Vj in V])


def reml_maximum(A, l, V, start):
    """argmax of the REML log-likelihood −½(log|Σ| + log|AᵀWA| + v̂ᵀWv̂) over log θ, with its
    textbook gradient ∂/∂θ_j = −½(tr(P V_j) − v̂ᵀWV_jWv̂) (Harville 1977)."""
    def nll(log_theta):
        theta = np.exp(log_theta)
        S, W, v, _, P = dense_terms(A, l, V, theta)
        value = 0.5 * (np.linalg.slogdet(S)[1] + np.linalg.slogdet(A.T @ W @ A)[1]
                       + v @ W @ v)
        Wv = W @ v
        grad = 0.5 * np.array([np.trace(P @ Vj) - Wv @ Vj @ Wv for Vj in V]) * theta
        return value, grad
    res = optimize.minimize(nll, np.log(start), jac=True, method="BFGS",
                            options={"gtol": 1e-8})
    assert np.max(np.abs(res.jac)) < 1e-6, res            # a stationary point
    return np.exp(res.x)


def indicator_components(n, parts, sigmas=None):
    """V_j = Diag(σ_n² [n ∈ part j])."""
    s2 = np.ones(n) if sigmas is None else np.asarray(sigmas) ** 2
    return [np.diag(np.where(np.isin(np.arange(n), p), s2, 0.0)) for p in parts]


def two_instruments(seed=0, n=80, truth=(2.25, 0.09)):
    """A quadratic trend observed alternately by a coarse and a fine instrument (σ = 1.5 and
    0.3 in truth, both stated as 1)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 10.0, n)
    A = np.c_[np.ones(n), t, t ** 2 / 10]
    even = np.arange(n) % 2 == 0
    sd = np.sqrt(np.where(even, truth[0], truth[1]))
    l = A @ [1.0, 2.0, 3.0] + rng.normal(0.0, 1.0, n) * sd
    return A, l, {"coarse": np.flatnonzero(even).tolist(), "fine": np.flatnonzero(~even).tolist()}


# -- the fixed point is the REML estimate ------------------------------------------------------
def test_per_group_fixed_point_is_the_reml_maximum() -> None:
    A, l, comp = two_instruments(seed=3)
    out = vce(LinearProblem(A, l), components=comp, tolerance=1e-11)
    got = [c.variance for c in out.components]
    V = indicator_components(len(l), comp.values())
    assert np.allclose(got, reml_maximum(A, l, V, [1.0, 1.0]), rtol=1e-5)
    # Förstner's multiplicative iteration reaches the same point
    mult = vce(LinearProblem(A, l), components=comp, tolerance=1e-11, method="multiplicative",
               max_iterations=1000)
    assert np.allclose([c.variance for c in mult.components], got, rtol=1e-8)
    # precision = inverse of the dense REML information; redundancy shares and Ω as sums
    _, W, v, Svv, P = dense_terms(A, l, V, got)
    assert np.allclose(out.covariance, np.linalg.inv(information(P, V)), rtol=1e-8)
    R = Svv @ W
    for c, idx in zip(out.components, comp.values(), strict=True):
        assert c.redundancy == pytest.approx(np.trace(R[np.ix_(idx, idx)]), rel=1e-9)
        assert c.omega == pytest.approx(v[idx] @ W[np.ix_(idx, idx)] @ v[idx], rel=1e-9)
        assert c.omega / c.redundancy == pytest.approx(1.0, abs=1e-9)   # f² = Ω_j/r_j = 1
        assert c.groups == idx and not c.at_zero
    assert sum(c.redundancy for c in out.components) == pytest.approx(len(l) - 3, rel=1e-12)
    # the final estimate uses the components: its Σ_x̂x̂ is the dense one, σ̂0² = 1
    assert np.allclose(out.result.covariance_theoretical, np.linalg.inv(A.T @ W @ A),
                       rtol=1e-8)
    assert out.result.variance_factor.estimate == pytest.approx(1.0, abs=1e-9)
    assert out.separable and out.messages == [] and out.iterations == len(out.history)


def test_single_component_is_the_variance_factor_with_2_sigma4_over_r() -> None:
    A, l, _ = two_instruments(seed=4)
    out = vce(LinearProblem(A, l), components={"all": list(range(len(l)))})
    (c,) = out.components
    plain = LinearProblem(A, l).estimate()
    assert c.variance == pytest.approx(plain.variance_factor.estimate, rel=1e-6)
    assert c.std == pytest.approx(c.variance * np.sqrt(2.0 / (len(l) - 3)), rel=1e-9)


def test_constant_plus_scale_fixed_point_is_the_reml_maximum() -> None:
    rng = np.random.default_rng(5)
    n = 90
    t = np.linspace(-1, 1, n)
    A = np.c_[np.ones(n), t]
    s = rng.uniform(0.5, 3.0, n)
    l = A @ [2.0, -1.0] + rng.normal(0, 1, n) * np.sqrt(0.5 + 0.2 * s ** 2)
    out = vce(LinearProblem(A, l), "constant_plus_scale", scale=s, tolerance=1e-11)
    V = [np.eye(n), np.diag(s ** 2)]
    got = [c.variance for c in out.components]
    assert [c.name for c in out.components] == ["constant", "scale"]
    assert np.allclose(got, reml_maximum(A, l, V, [1.0, 1.0]), rtol=1e-5)
    _, _, _, _, P = dense_terms(A, l, V, got)
    assert np.allclose(out.covariance, np.linalg.inv(information(P, V)), rtol=1e-8)
    assert np.allclose(out.group_factors, got[0] + got[1] * s ** 2)
    mult = vce(LinearProblem(A, l), "constant_plus_scale", scale=s, tolerance=1e-9,
               method="multiplicative", max_iterations=5000)
    assert np.allclose([c.variance for c in mult.components], got, rtol=1e-5)
    assert mult.iterations > 3 * out.iterations       # linear convergence of (8.3)


# -- the grouped formulas are the general form (8.5) -----------------------------------------
def point_groups(seed=6, n_pts=30):
    """2D points with full 2×2 covariance blocks observing a planar similarity (linear in
    (a, b, c, d)): the setting of seed ch. 8 (correlated groups, scale per point)."""
    rng = np.random.default_rng(seed)
    u, w = rng.uniform(-5, 5, (2, n_pts))
    A = np.zeros((2 * n_pts, 4))
    A[0::2] = np.c_[np.ones(n_pts), np.zeros(n_pts), u, -w]
    A[1::2] = np.c_[np.zeros(n_pts), np.ones(n_pts), w, u]
    blocks = []
    for _ in range(n_pts):
        M = rng.normal(size=(2, 2))
        blocks.append(M @ M.T + 0.3 * np.eye(2))
    s = rng.uniform(0.5, 4.0, n_pts)
    l = A @ [1.0, -2.0, 0.9, 0.2]
    for i, B in enumerate(blocks):
        l[2 * i:2 * i + 2] += rng.multivariate_normal(np.zeros(2), (0.6 + 0.1 * s[i] ** 2) * B)
    grp = Groups.uniform(n_pts, 2)
    S0 = np.zeros((2 * n_pts, 2 * n_pts))
    for i, B in enumerate(blocks):
        S0[2 * i:2 * i + 2, 2 * i:2 * i + 2] = B
    return A, l, grp, blocks, s, S0


def test_grouped_update_equals_the_general_form_8_5_and_corrected_8_22() -> None:
    A, l, grp, blocks, s, S0 = point_groups()
    cov = build_covariance(A.shape[0], grp, blocks=blocks)
    problem = LinearProblem(A, l, covariance=cov, groups=grp)
    with pytest.raises(NotConverged) as err:
        vce(problem, "constant_plus_scale", scale=s, method="multiplicative", max_iterations=4)
    history = err.value.extra["history"]
    assert len(history) == 4 and err.value.path == ("options", "variance_components",
                                                    "max_iterations")
    s2 = np.repeat(s ** 2, 2)
    V = [S0, s2[:, None] ** 0.5 * S0 * s2[None, :] ** 0.5]
    R_total = A.shape[0] - 4
    for h in history:
        theta = np.array(h["variances"])
        _, W, v, Svv, _ = dense_terms(A, l, V, theta)
        assert np.allclose(h["factors"], general_update(W, v, Svv, V), rtol=1e-9)
        # partial redundancies r^(j) = θ_j tr(WV_jWΣ_vv) sum to R (corrected (8.22))
        shares = [t * np.trace(W @ Vj @ W @ Svv) for t, Vj in zip(theta, V, strict=True)]
        assert np.allclose(h["redundancy"], shares, rtol=1e-9)
        assert sum(h["redundancy"]) == pytest.approx(R_total, rel=1e-10)
    # the multiplicative step (8.3): σ²(ν+1) = f²(ν) σ²(ν)
    for a, b in itertools.pairwise(history):
        assert np.allclose(b["variances"], np.multiply(a["variances"], a["factors"]))
    # (8.22) as printed, Σ(f1² + s² f2²) w r = R, is false away from f = 1 (seed erratum)
    f1, f2 = history[0]["factors"]
    w = 1.0 / (1.0 + s ** 2)
    r = LinearProblem(A, l, covariance=cov.scaled_groups(grp, 1 / w), groups=grp
                      ).estimate().diagnostics.redundancy
    assert abs(float(np.sum((f1 + s ** 2 * f2) * w * r)) - R_total) > 1.0


def test_full_covariance_matrix_within_components() -> None:
    """A full matrix correlating observations inside a component is allowed (Σ stays
    Σ_j σ_j² V_j); across components it is refused with the path."""
    A, l, comp = two_instruments(seed=7, n=40)
    n = len(l)
    rng = np.random.default_rng(8)
    S0 = np.zeros((n, n))
    for idx in comp.values():
        M = rng.normal(size=(len(idx), len(idx)))
        S0[np.ix_(idx, idx)] = M @ M.T / len(idx) + np.eye(len(idx))
    cov = build_covariance(n, Groups(n), matrix=S0)
    out = vce(LinearProblem(A, l, covariance=cov), components=comp, tolerance=1e-11)
    V = [np.where(np.isin(np.arange(n), idx)[:, None] & np.isin(np.arange(n), idx)[None, :],
                  S0, 0.0) for idx in comp.values()]
    got = [c.variance for c in out.components]
    assert np.allclose(got, reml_maximum(A, l, V, [1.0, 1.0]), rtol=1e-5)
    _, _, _, _, P = dense_terms(A, l, V, got)
    assert np.allclose(out.covariance, np.linalg.inv(information(P, V)), rtol=1e-7)
    S0[0, 1] = S0[1, 0] = 0.1                     # observation 0 (coarse) with 1 (fine)
    cov = build_covariance(n, Groups(n), matrix=S0)
    with pytest.raises(InvalidInput, match="different components") as err:
        vce(LinearProblem(A, l, covariance=cov), components=comp)
    assert err.value.path == ("options", "variance_components", "components")


# -- Monte Carlo: recovered within the reported precision at the claimed rate -----------------
def test_monte_carlo_per_group_coverage() -> None:
    truth = np.array([2.25, 0.09])
    K = 200
    est, sd = np.empty((K, 2)), np.empty((K, 2))
    for k in range(K):
        A, l, comp = two_instruments(seed=1000 + k, n=160, truth=tuple(truth))
        out = vce(LinearProblem(A, l), components=comp)
        est[k] = [c.variance for c in out.components]
        sd[k] = [c.std for c in out.components]
    inside = np.abs(est - truth) <= 2 * sd
    for j in range(2):
        check = binomial_test(int(inside[:, j].sum()), K, 0.9545)
        assert check.accepted, check
        # unbiased (REML) and the reported precision is the scatter
        assert abs(est[:, j].mean() - truth[j]) < 4 * est[:, j].std() / np.sqrt(K)
        assert est[:, j].std() / np.median(sd[:, j]) == pytest.approx(1.0, abs=0.15)


def test_monte_carlo_constant_plus_scale_recovers_both() -> None:
    truth = np.array([0.5, 0.2])
    K = 80
    est, sd = np.empty((K, 2)), np.empty((K, 2))
    n = 240
    t = np.linspace(-1, 1, n)
    A = np.c_[np.ones(n), t, t ** 2]
    s = np.linspace(0.5, 4.0, n)[np.random.default_rng(9).permutation(n)]
    for k in range(K):
        rng = np.random.default_rng(2000 + k)
        l = A @ [1.0, 2.0, 0.5] + rng.normal(0, 1, n) * np.sqrt(truth[0] + truth[1] * s ** 2)
        out = vce(LinearProblem(A, l), "constant_plus_scale", scale=s)
        est[k] = [c.variance for c in out.components]
        sd[k] = [c.std for c in out.components]
        assert out.separable
    inside = np.abs(est - truth) <= 2 * sd
    for j in range(2):
        check = binomial_test(int(inside[:, j].sum()), K, 0.9545)
        assert check.accepted, check
        assert abs(est[:, j].mean() - truth[j]) < 4 * est[:, j].std() / np.sqrt(K)
    # the reported correlation of the two estimates is their Monte Carlo correlation
    rho = out.correlation[0, 1]
    assert rho < -0.5
    assert np.corrcoef(est.T)[0, 1] == pytest.approx(rho, abs=0.2)


# -- non-linear and Gauss–Helmert paths ------------------------------------------------------
def test_explicit_formula_satisfies_the_dense_fixed_point() -> None:
    rng = np.random.default_rng(10)
    n = 60
    t = np.linspace(0.0, 4.0, n)
    coarse = np.arange(n) < 30
    sd = np.where(coarse, 0.05, 0.01)
    l = 3.0 * np.exp(-0.7 * t) + rng.normal(0, 1, n) * sd
    comp = {"coarse": np.flatnonzero(coarse).tolist(), "fine": np.flatnonzero(~coarse).tolist()}
    problem = ExplicitProblem("a*exp(-b*t)", {"t": t.tolist()}, l.tolist(), {"a": 1, "b": 1},
                              covariance=build_covariance(n, Groups(n), sigma=0.02))
    out = vce(problem, components=comp, tolerance=1e-10)
    a, b = out.result.values
    J = np.c_[np.exp(-b * t), -a * t * np.exp(-b * t)]          # Jacobian at x̂
    V = indicator_components(n, comp.values(), np.full(n, 0.02))
    theta = [c.variance for c in out.components]
    S = sum(th * Vj for th, Vj in zip(theta, V, strict=True))
    W = np.linalg.inv(S)
    Ninv = np.linalg.inv(J.T @ W @ J)
    v = out.result.residuals
    assert np.allclose(v, a * np.exp(-b * t) - l)
    Svv = S - J @ Ninv @ J.T
    assert np.allclose(general_update(W, v, Svv, V), 1.0, atol=1e-8)
    P = W @ Svv @ W
    assert np.allclose(out.covariance, np.linalg.inv(information(P, V)), rtol=1e-6)
    truth = (0.05 / 0.02) ** 2, (0.01 / 0.02) ** 2
    for c, tr in zip(out.components, truth, strict=True):
        assert abs(c.variance - tr) < 3 * c.std


def circle_points(seed=11, n=40):
    rng = np.random.default_rng(seed)
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    P = np.c_[3 + 5 * np.cos(phi), -1 + 5 * np.sin(phi)]
    sd = np.where(np.arange(n) < n // 2, 0.3, 0.05)
    blocks = []
    for _ in range(n):
        M = rng.normal(size=(2, 2))
        blocks.append(M @ M.T + 0.5 * np.eye(2))
    noisy = P.copy()
    for i, B in enumerate(blocks):
        noisy[i] += rng.multivariate_normal(np.zeros(2), sd[i] ** 2 * B)
    comp = {"coarse": list(range(n // 2)), "fine": list(range(n // 2, n))}
    return noisy, blocks, comp


def gh_oracle(result, blocks, theta, comp):
    """(8.5) and the information in observation space from the circle's Jacobians at the
    estimate: Σ_v̂v̂ = Σ Bᵀ (W_gg − W_gg X N⁻¹ Xᵀ W_gg) B Σ, P = W Σ_v̂v̂ W."""
    m = Circle2D()
    x = result.values
    Y = result.fitted.reshape(-1, 2)
    n = len(Y)
    By = m.jacobian_y(x, Y)[:, 0, :]
    X = m.jacobian_x(x, Y)[:, 0, :]
    B = np.zeros((n, 2 * n))
    for i in range(n):
        B[i, 2 * i:2 * i + 2] = By[i]
    V = []
    for idx in comp.values():
        Vj = np.zeros((2 * n, 2 * n))
        for i in idx:
            Vj[2 * i:2 * i + 2, 2 * i:2 * i + 2] = blocks[i]
        V.append(Vj)
    S = sum(t * Vj for t, Vj in zip(theta, V, strict=True))
    Wgg = np.linalg.inv(B @ S @ B.T)
    Ninv = np.linalg.inv(X.T @ Wgg @ X)
    Svv = S @ B.T @ (Wgg - Wgg @ X @ Ninv @ X.T @ Wgg) @ B @ S
    W = np.linalg.inv(S)
    return general_update(W, result.residuals, Svv, V), information(W @ Svv @ W, V), Svv @ W


@pytest.mark.parametrize("path", ["catalog", "implicit"])
def test_gauss_helmert_groups_are_points(path: str) -> None:
    P, blocks, comp = circle_points()
    n = len(P)
    grp = Groups.uniform(n, 2)
    cov = build_covariance(2 * n, grp, blocks=blocks)
    if path == "catalog":
        m = Circle2D()
        problem = PointProblem(lambda *a, **k: fit_point_model(m, *a, **k), P, cov, model=m)
    else:
        problem = ImplicitProblem("sqrt((x-a)**2 + (y-b)**2) - r",
                                  {"x": P[:, 0].tolist(), "y": P[:, 1].tolist()},
                                  {"a": 3, "b": -1, "r": 5}, covariance=cov)
    plain = problem.estimate()
    out = vce(problem, components=comp, tolerance=1e-10)
    # first update from the unit-scaled estimate: the dense observation-space (8.5)
    f2, _, _ = gh_oracle(plain, blocks, [1.0, 1.0], comp)
    assert np.allclose(out.history[0]["factors"], f2, rtol=1e-6)
    theta = [c.variance for c in out.components]
    f2, info, R = gh_oracle(out.result, blocks, theta, comp)
    assert np.allclose(f2, 1.0, atol=1e-7)
    assert np.allclose(out.covariance, np.linalg.inv(info), rtol=1e-5)
    for c, idx in zip(out.components, comp.values(), strict=True):
        rows = np.ravel([[2 * i, 2 * i + 1] for i in idx])
        assert c.redundancy == pytest.approx(np.trace(R[np.ix_(rows, rows)]), rel=1e-6)
    assert sum(c.redundancy for c in out.components) == pytest.approx(n - 3, rel=1e-9)
    for c, tr in zip(out.components, (0.09, 0.0025), strict=True):
        assert abs(c.variance - tr) < 3 * c.std


# -- not separable, going to zero, too little redundancy --------------------------------------
def test_constant_scale_is_not_separable() -> None:
    A, l, _ = two_instruments(seed=12)
    n = len(l)
    out = vce(LinearProblem(A, l), "constant_plus_scale", scale=np.full(n, 2.0))
    assert not out.separable and out.covariance is None
    assert all(c.std is None for c in out.components)
    assert any("not separable" in m for m in out.messages)
    # only σ1² + 4σ2² is determined: it is the plain variance factor
    total = out.components[0].variance + 4 * out.components[1].variance
    assert total == pytest.approx(LinearProblem(A, l).estimate().variance_factor.estimate,
                                  rel=1e-6)
    # nearly constant: estimable in principle, but the estimates are almost collinear
    s = 2.0 + np.random.default_rng(13).uniform(-0.01, 0.01, n)
    out = vce(LinearProblem(A, l), "constant_plus_scale", scale=s, max_iterations=500)
    assert not out.separable and abs(out.correlation[0, 1]) > 0.99
    assert any("hardly separable" in m for m in out.messages)


def test_component_going_to_zero_is_held_and_reported() -> None:
    """The large-scale groups fit exactly: the REML optimum is on the boundary σ2² = 0."""
    rng = np.random.default_rng(14)
    n = 80
    t = np.linspace(-1, 1, n)
    A = np.c_[np.ones(n), t]
    s = np.where(np.arange(n) % 2 == 0, 0.1, 3.0)
    l = A @ [1.0, 1.0] + np.where(s < 1, rng.normal(0, 1.0, n), rng.normal(0, 0.05, n))
    for method in ("scoring", "multiplicative"):
        out = vce(LinearProblem(A, l), "constant_plus_scale", scale=s, method=method,
                  max_iterations=2000)
        const, scale = out.components
        assert scale.at_zero and not const.at_zero
        assert scale.variance == pytest.approx(1e-8, rel=1e-9)
        assert any("'scale' goes to zero" in m for m in out.messages)
        # oracle: the REML maximum with σ2² ≥ 0 (bounded optimisation), and the score of σ2²
        # is not positive there (Kuhn–Tucker)
        V = [np.eye(n), np.diag(s ** 2)]
        _, W, v, Svv, _ = dense_terms(A, l, V, [const.variance, scale.variance])
        f2 = general_update(W, v, Svv, V)
        assert f2[0] == pytest.approx(1.0, abs=1e-5) and f2[1] < 1.0
        plain = LinearProblem(A, l).estimate().variance_factor.estimate
        assert const.variance == pytest.approx(plain, rel=1e-4)


def test_component_without_redundancy_is_refused_with_path() -> None:
    A, l, comp = two_instruments(seed=15, n=20)
    A = np.c_[A, np.zeros(20)]
    A[5, 3] = 1.0                      # observation 5 alone determines the 4th parameter
    comp = {"solo": [5], "rest": [k for k in range(20) if k != 5]}
    with pytest.raises(InvalidInput, match="no redundancy") as err:
        vce(LinearProblem(A, l), components=comp)
    assert err.value.path == ("options", "variance_components", "components", "solo")


def test_component_with_little_redundancy_is_flagged() -> None:
    A, l, _ = two_instruments(seed=19, n=60)
    comp = {"few": [0, 59], "rest": list(range(1, 59))}
    out = vce(LinearProblem(A, l), components=comp)
    few = out.components[0]
    R = np.eye(60) - A @ np.linalg.inv(A.T @ np.diag(1 / out.group_factors) @ A) @ A.T @ \
        np.diag(1 / out.group_factors)
    assert few.redundancy == pytest.approx(R[0, 0] + R[59, 59], rel=1e-9) and few.redundancy < 2
    assert any("'few' is estimated from a redundancy of only" in m for m in out.messages)


@pytest.mark.parametrize(("kwargs", "path"), [
    ({"components": {"a": [0, 1], "b": [1, 2, 3]}}, ("components", "b", 0)),
    ({"components": {"a": [0, 1], "b": [2, 9]}}, ("components", "b", 1)),
    ({"components": {"a": [0, 1], "b": [2]}}, ("components",)),
    ({"components": {"a": [0, 1, 2, 3], "b": []}}, ("components", "b")),
    ({"scale": [1, 2, 3, 4]}, ("scale",)),
    ({"model": "constant_plus_scale", "scale": [1, 2, 3]}, ("scale",)),
    ({"model": "constant_plus_scale", "scale": [0, 0, 0, 0]}, ("scale",)),
    ({"model": "constant_plus_scale", "components": {"a": [0, 1, 2, 3]}}, ("components",)),
    ({"model": "random"}, ("model",)),
    ({"components": {"a": [0, 1, 2, 3]}, "method": "newton"}, ("method",)),
    ({"components": {"a": [0, 1, 2, 3]}, "tolerance": 0.0}, ("tolerance",)),
])
def test_engine_rejects_bad_options_with_path(kwargs, path) -> None:
    A = np.c_[np.ones(4), np.arange(4.0)]
    problem = LinearProblem(A, [0.1, 1.2, 1.9, 3.2])
    kwargs = dict(kwargs)
    model = kwargs.pop("model", "per_group")
    with pytest.raises(InvalidInput) as err:
        vce(problem, model, **kwargs)
    assert err.value.path == ("options", "variance_components", *path)


# -- through HTTP ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def test_api_linear_per_group(client: TestClient) -> None:
    A, l, comp = two_instruments(seed=16)
    body = {"design_matrix": A.tolist(), "observations": l.tolist(),
            "options": {"variance_components": {"components": comp, "tolerance": 1e-10}}}
    doc = ok(client.post("/v1/adjust/linear", json=body))
    rep = doc["variance_components"]
    V = indicator_components(len(l), comp.values())
    truth = reml_maximum(A, l, V, [1.0, 1.0])
    assert [c["name"] for c in rep["components"]] == ["coarse", "fine"]
    assert np.allclose([c["variance"] for c in rep["components"]], truth, rtol=1e-5)
    assert rep["model"] == "per_group" and rep["converged"] and rep["separable"]
    assert rep["iterations"] == len(rep["history"])
    _, W, _, _, _ = dense_terms(A, l, V, truth)
    assert np.allclose(doc["covariance"]["theoretical"], np.linalg.inv(A.T @ W @ A), rtol=1e-5)
    assert doc["variance_factor"]["estimate"] == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(rep["group_factors"], np.where(np.arange(len(l)) % 2 == 0, *truth))
    assert len(doc["diagnostics"]) == len(l)


def test_api_catalog_and_implicit(client: TestClient) -> None:
    P, _blocks, comp = circle_points(n=30)
    vc = {"components": comp}
    cat = ok(client.post("/v1/fit/circle2d", json={
        "points": P.tolist(), "covariance": {"sigma": 0.1},
        "options": {"variance_components": vc}}))
    imp = ok(client.post("/v1/fit/expression", json={
        "constraint": "sqrt((x-a)**2 + (y-b)**2) - r",
        "observed": {"x": P[:, 0].tolist(), "y": P[:, 1].tolist()},
        "parameters": {"a": 3, "b": -1, "r": 5}, "covariance": {"sigma": 0.1},
        "options": {"variance_components": vc}}))
    a = [c["variance"] for c in cat["variance_components"]["components"]]
    b = [c["variance"] for c in imp["variance_components"]["components"]]
    assert np.allclose(a, b, rtol=1e-5)
    assert a[0] > 10 * a[1]
    assert "geometry" in cat


def test_api_constant_plus_scale_messages(client: TestClient) -> None:
    A, l, _ = two_instruments(seed=17)
    body = {"design_matrix": A.tolist(), "observations": l.tolist(),
            "options": {"variance_components": {"model": "constant_plus_scale",
                                                "scale": [2.0] * len(l)}}}
    doc = ok(client.post("/v1/adjust/linear", json=body))
    rep = doc["variance_components"]
    assert rep["separable"] is False and rep["covariance"] is None
    assert all(c["std"] is None for c in rep["components"])
    assert "not separable" in " ".join(rep["messages"])


@pytest.mark.parametrize(("vc", "code", "loc"), [
    ({"components": {"a": [0, 1, 2], "b": [2, 3]}}, "invalid_input",
     ["options", "variance_components", "components", "b", 0]),
    ({"components": {"a": [0, 1]}}, "invalid_input",
     ["options", "variance_components", "components"]),
    ({"model": "constant_plus_scale"}, "invalid_input",
     ["options", "variance_components", "scale"]),
    ({"components": {"a": [0, 1, 2, 3]}, "max_iterations": 0}, "validation_error",
     ["options", "variance_components", "max_iterations"]),
    ({"components": {"a": [0, 1.5]}}, "validation_error",
     ["options", "variance_components", "components", "a", 1]),
    ({"model": "other"}, "validation_error", ["options", "variance_components", "model"]),
])
def test_api_bad_options_are_422_with_path(client: TestClient, vc, code, loc) -> None:
    body = {"design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]],
            "observations": [0.1, 1.9, 3.1, 10.9], "options": {"variance_components": vc}}
    r = client.post("/v1/adjust/linear", json=body)
    assert r.status_code == 422, r.text
    doc = r.json()
    assert doc["code"] == code
    assert doc["errors"][0]["loc"] == loc


def test_api_one_strategy_and_not_converged(client: TestClient) -> None:
    A, l, comp = two_instruments(seed=18)
    body = {"design_matrix": A.tolist(), "observations": l.tolist(),
            "options": {"variance_components": {"components": comp}, "outliers": "snooping"}}
    assert client.post("/v1/adjust/linear", json=body).status_code == 422
    body["options"] = {"variance_components": {"components": comp, "max_iterations": 1}}
    r = client.post("/v1/adjust/linear", json=body)
    assert r.status_code == 422 and r.json()["code"] == "not_converged"
    assert "history" in r.text
