"""Triplet closure test (seed ch. 26): the Jacobian of the composition against finite
differences, the misclosure against the seed's own (corrected) constraint formulas (26.11) and
(26.14), both directions and both chains on exactly consistent triplets, Monte Carlo (the
statistic is χ²_d: KS test, rejection rate at α) with independent and correlated results, and
the errors."""

import numpy as np
import pytest
from scipy import stats

from engine.errors import InvalidCovariance, InvalidInput, SingularConstraints
from engine.matching.triplet import MODELS, closure, triplet_check, triplet_input
from engine.monte_carlo import binomial_count_test, uniformity_test


def mat(theta):
    """Independent: Diag(G, R) from the seed's (26.2)/(26.3) layout."""
    t = theta
    if len(t) == 2:
        return np.array([[1, 0, t[0]], [0, 1, t[1]], [0, 0, 1.0]]), np.eye(2)
    G = np.array([[t[0], t[2], t[4]], [t[1], t[3], t[5]], [0, 0, 1.0]])
    R = np.array([[t[6], t[7]], [0, 1.0]]) if len(t) == 8 else np.eye(2)
    return G, R


def params(G, R, d):
    if d == 2:
        return np.array([G[0, 2], G[1, 2]])
    out = [G[0, 0], G[1, 0], G[0, 1], G[1, 1], G[0, 2], G[1, 2]]
    return np.array(out + ([R[0, 0], R[0, 1]] if d == 8 else []))


def random_theta(rng, d):
    if d == 2:
        return rng.normal(0, 3, 2)
    A = np.eye(2) + rng.normal(0, 0.05, (2, 2))
    t = [A[0, 0], A[1, 0], A[0, 1], A[1, 1], *rng.normal(0, 3, 2)]
    return np.array(t + ([1 + rng.normal(0, 0.1), rng.normal(0, 5)] if d == 8 else []))


def consistent_triplet(rng, d, maps, chain):
    """T12, T23 random (forward maps), the third from them, then expressed in ``maps``."""
    f12, f23 = random_theta(rng, d), random_theta(rng, d)
    G12, R12 = mat(f12)
    G23, R23 = mat(f23)
    G13, R13 = G23 @ G12, R23 @ R12
    third = (np.linalg.inv(G13), np.linalg.inv(R13)) if chain == "cyclic" else (G13, R13)
    fwd = [(G12, R12), (G23, R23), third]
    if maps == "second_to_first":
        fwd = [(np.linalg.inv(G), np.linalg.inv(R)) for G, R in fwd]
    return np.array([params(G, R, d) for G, R in fwd])


def random_cov(rng, d, scale):
    L = rng.normal(size=(d, d))
    return (L @ L.T / d + 0.3 * np.eye(d)) * scale**2


@pytest.mark.parametrize("model", list(MODELS))
@pytest.mark.parametrize("maps", ["first_to_second", "second_to_first"])
@pytest.mark.parametrize("chain", ["cyclic", "open"])
def test_consistent_triplets_close_and_the_jacobian_matches_finite_differences(model, maps,
                                                                              chain):
    rng = np.random.default_rng(26)
    d = len(MODELS[model])
    thetas = consistent_triplet(rng, d, maps, chain)
    c, J, _ = closure(thetas, model, maps, chain)
    np.testing.assert_allclose(c, 0.0, atol=1e-12)
    thetas = thetas + rng.normal(0, 0.01, thetas.shape)      # away from closure as well
    c, J, _ = closure(thetas, model, maps, chain)
    h = 1e-6
    fd = np.zeros_like(J)
    for k in range(3 * d):
        tp, tm = thetas.copy().ravel(), thetas.copy().ravel()
        tp[k] += h
        tm[k] -= h
        fd[:, k] = (closure(tp.reshape(3, d), model, maps, chain)[0]
                    - closure(tm.reshape(3, d), model, maps, chain)[0]) / (2 * h)
    np.testing.assert_allclose(J, fd, atol=1e-8)


def test_the_seed_constraints_corrected():
    """(26.11) as printed and (26.14) with the missing −1 on the (1,1) and (2,2) entries are
    the seed's convention second_to_first, cyclic (G1 G2 G3 = I)."""
    rng = np.random.default_rng(2614)
    th = np.concatenate([random_theta(rng, 8) for _ in range(3)])
    t = np.r_[0.0, th]                                   # 1-based like the seed
    m11 = t[1] * t[9] + t[3] * t[10]
    m12 = t[1] * t[11] + t[3] * t[12]
    m21 = t[2] * t[9] + t[4] * t[10]
    m22 = t[2] * t[11] + t[4] * t[12]
    printed_G = np.array([
        t[17] * m11 + t[18] * m12, t[17] * m21 + t[18] * m22,
        t[19] * m11 + t[20] * m12, t[19] * m21 + t[20] * m22,
        t[5] + t[1] * t[13] + t[3] * t[14] + t[21] * m11 + t[22] * m12,
        t[6] + t[2] * t[13] + t[4] * t[14] + t[21] * m21 + t[22] * m22])
    c_R = np.array([t[7] * t[15] * t[23] - 1, t[8] + t[7] * t[16] + t[7] * t[15] * t[24]])
    c, _, _ = closure(th.reshape(3, 8), "affine_radiometric", "second_to_first", "cyclic")
    corrected_G = printed_G - np.array([1, 0, 0, 1, 0, 0])
    np.testing.assert_allclose(c, np.r_[corrected_G, c_R], atol=1e-13)
    assert abs(printed_G[0] - c[0] - 1.0) < 1e-13          # the printed row 1 is off by 1


def test_shift_model_in_closed_form():
    rng = np.random.default_rng(3)
    p = rng.normal(0, 2, (3, 2))
    S = [random_cov(rng, 2, 0.1) for _ in range(3)]
    inp = triplet_input(list(p), S, "shift")
    r = triplet_check(inp, "shift", maps="first_to_second", chain="cyclic")
    c = p.sum(axis=0)
    C = S[0] + S[1] + S[2]
    np.testing.assert_allclose(r["misclosure"], c, atol=1e-14)
    np.testing.assert_allclose(r["covariance"], C, atol=1e-15)
    X = c @ np.linalg.solve(C, c)
    assert r["test"]["statistic"] == pytest.approx(X, rel=1e-12)
    assert r["test"]["p_value"] == pytest.approx(stats.chi2.sf(X, 2), rel=1e-10)
    assert r["test"]["critical_value"] == pytest.approx(13.815510557964274)
    # open chain: c = p12 + p23 − p13
    r = triplet_check(inp, "shift", maps="first_to_second", chain="open")
    np.testing.assert_allclose(r["misclosure"], p[0] + p[1] - p[2], atol=1e-14)


def _monte_carlo(rng, model, K, joint_sigma, fit, maps="first_to_second"):
    d = len(MODELS[model])
    truth = consistent_triplet(rng, d, maps, "cyclic")
    L = np.linalg.cholesky(joint_sigma + 1e-30 * np.eye(3 * d))
    X = np.empty(K)
    for k in range(K):
        th = truth + (L @ rng.standard_normal(3 * d)).reshape(3, d)
        X[k] = triplet_check(fit(th), model, maps=maps, chain="cyclic",
                             alpha=0.05)["test"]["statistic"]
    return X


@pytest.mark.parametrize("model", ["affine", "affine_radiometric"])
def test_monte_carlo_independent(model):
    rng = np.random.default_rng(500 + len(model))
    d = len(MODELS[model])
    blocks = [random_cov(rng, d, 2e-3) for _ in range(3)]
    S = np.zeros((3 * d, 3 * d))
    for i, B in enumerate(blocks):
        S[i * d:(i + 1) * d, i * d:(i + 1) * d] = B
    K = 500
    X = _monte_carlo(rng, model, K, S, lambda th: triplet_input(list(th), blocks, model))
    p = stats.chi2.sf(X, d)
    assert uniformity_test(p).accepted
    assert binomial_count_test("rejections", int(np.sum(p < 0.05)), K, 0.05).accepted
    assert abs(X.mean() - d) < 4 * np.sqrt(2 * d / K)


def test_monte_carlo_correlated_results_need_their_correlation():
    """Results correlated by ρ = 0.45: the test with ρ (or with the equivalent joint matrix)
    is χ²_6; ignoring the correlation inflates the statistic and fails the KS test."""
    rng = np.random.default_rng(4545)
    d, rho, K = 6, 0.45, 500
    blocks = [random_cov(rng, d, 2e-3) for _ in range(3)]
    roots = []
    for B in blocks:
        w, V = np.linalg.eigh(B)
        roots.append(V @ np.diag(np.sqrt(w)) @ V.T)
    S = np.block([[blocks[i] if i == j else rho * roots[i] @ roots[j] for j in range(3)]
                  for i in range(3)])
    seed_state = rng.bit_generator.state
    X_rho = _monte_carlo(rng, "affine", K, S,
                         lambda th: triplet_input(list(th), blocks, "affine", rho=rho))
    assert uniformity_test(stats.chi2.sf(X_rho, d)).accepted
    # the same model as a joint matrix and as cross blocks: the same statistics
    cross = {(0, 1): S[:6, 6:12], (0, 2): S[:6, 12:], (1, 2): S[6:12, 12:]}
    for fit in (lambda th: triplet_input(list(th), None, "affine", joint=S),
                lambda th: triplet_input(list(th), blocks, "affine", cross=cross)):
        rng.bit_generator.state = seed_state
        np.testing.assert_allclose(_monte_carlo(rng, "affine", 40, S, fit), X_rho[:40],
                                   rtol=1e-8)
    rng.bit_generator.state = seed_state
    X_ind = _monte_carlo(rng, "affine", 200, S,
                         lambda th: triplet_input(list(th), blocks, "affine"))
    assert not uniformity_test(stats.chi2.sf(X_ind, d)).accepted
    assert X_ind.mean() > 1.5 * d


def test_seed_correlation_model_degenerates_near_identity():
    """(26.25), ρ = −½, with equal covariances at identity transformations: Σ_cc = 0 in
    every direction (the notes' degeneracy) — reported, not tested on rounding noise."""
    S = np.diag([4e-6] * 4 + [1e-3] * 2)
    ident = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    with pytest.raises(SingularConstraints):
        triplet_check(triplet_input([ident] * 3, [S] * 3, "affine", rho=-0.5), "affine",
                      maps="first_to_second", chain="cyclic")
    near = [[1.01, 0.0, 0.0, 1.0, 0.5, 0.0], [1.0, 0.01, 0.0, 1.0, 0.0, 0.3],
            np.r_[ident[:4], -0.5, -0.3]]
    r = triplet_check(triplet_input(near, [S] * 3, "affine", rho=-0.5), "affine",
                      maps="first_to_second", chain="cyclic")
    ind = triplet_check(triplet_input(near, [S] * 3, "affine"), "affine",
                        maps="first_to_second", chain="cyclic")
    assert np.trace(r["covariance"]) < 1e-3 * np.trace(ind["covariance"])
    assert r["warnings"]


def test_rank_deficient_misclosure_uses_fewer_degrees_of_freedom():
    rng = np.random.default_rng(8)
    blocks = []
    for _ in range(3):
        B = np.zeros((8, 8))
        B[:6, :6] = random_cov(rng, 6, 1e-3)            # s, t known exactly
        blocks.append(B)
    th = consistent_triplet(rng, 8, "first_to_second", "cyclic")
    r = triplet_check(triplet_input(list(th), blocks, "affine_radiometric"),
                      "affine_radiometric", maps="first_to_second", chain="cyclic")
    assert r["test"]["degrees_of_freedom"] == 6
    assert "rank 6" in r["warnings"][0]
    assert np.isnan(r["normalised"][6])


def test_errors_name_the_field():
    S = np.eye(6) * 1e-4
    good = [[1, 0, 0, 1, 0, 0]] * 3
    cases = [
        (lambda: triplet_input(good[:2], [S] * 2, "affine"), InvalidInput, ("transformations",)),
        (lambda: triplet_input([[1, 0, 0, 1, 0], *good[1:]], [S] * 3, "affine"), InvalidInput,
         ("transformations", 0, "parameters")),
        (lambda: triplet_input(good, [S, -S, S], "affine"), InvalidCovariance,
         ("transformations", 1, "covariance")),
        (lambda: triplet_input(good, [S, S, None], "affine"), InvalidInput,
         ("transformations", 2, "covariance")),
        (lambda: triplet_input(good, [S] * 3, "affine", rho=-0.7), InvalidCovariance,
         ("correlation",)),
        (lambda: triplet_input(good, [S] * 3, "affine", cross={(0, 1): 2 * S}),
         InvalidCovariance, ("cross_covariances", "t1_t2")),
        (lambda: triplet_input(good, [S] * 3, "affine", joint=np.eye(18), rho=0.1),
         InvalidInput, ("correlation",)),
        (lambda: triplet_input(good, [S] * 3, "affine", joint=np.eye(18)), InvalidInput,
         ("transformations", 0, "covariance")),
        (lambda: triplet_check(triplet_input(good, [0 * S] * 3, "affine"), "affine",
                               maps="first_to_second", chain="cyclic"),
         SingularConstraints, ("transformations",)),
    ]
    for make, exc, path in cases:
        with pytest.raises(exc) as info:
            make()
        assert info.value.path == path, (info.value.path, info.value.detail)
