"""Local affinity of a homography (seed ch. 31): the notes' test vector, A against finite
differences of the mapping, the Jacobians against finite differences, the decomposition
recomposes (expm, numpy's SVD and QR), the corrected relations cond ≈ e^{2 d_s} and the
cosh/sinh shear, the normal-stereo affinity and condition number (31.37)–(31.43), the window
error against a brute-force grid, the covariances by Monte Carlo, and the errors."""

import numpy as np
import pytest
from scipy import linalg

from engine.errors import DegenerateConfiguration, InvalidCovariance, InvalidInput
from engine.matching.affinity import (
    affinity_at,
    affinity_jacobian,
    decompose,
    decomposition_jacobian,
    local_affinity,
)
from engine.monte_carlo import bias_test, covariance_lr_test, whitened_scatter_test

H_SEED = np.array([[1.1, 0.05, 3], [0.02, 0.95, -2], [0.001, -0.0005, 1]])
B1, B2 = np.eye(2), np.array([[0.0, -1.0], [1.0, 0.0]])
B3, B4 = np.array([[0.0, 1.0], [1.0, 0.0]]), np.diag([1.0, -1.0])


def mapping(H, x):
    y = H @ np.r_[x, 1.0]
    return y[:2] / y[2]


def random_homography(rng):
    H = np.eye(3) + rng.normal(0, 0.1, (3, 3))
    H[2, :2] = rng.normal(0, 2e-3, 2)
    return H


def test_the_notes_test_vector():
    r = local_affinity(H_SEED, [[30.0, 10.0]])["points"][0]
    np.testing.assert_allclose(r["image"], [35.6097561, 7.90243902], atol=1e-8)
    np.testing.assert_allclose(r["A"], [[1.03842951, 0.0661511], [0.0118025, 0.93068412]],
                               atol=1e-8)
    d = r["decomposition"]
    np.testing.assert_allclose([d["p1"], d["p2"], d["p3"], d["p4"]],
                               [-0.01746703, -0.02763558, 0.03963842, 0.05478717], atol=1e-8)
    assert d["scale"] == pytest.approx(0.98268464, abs=1e-8)
    assert np.degrees(d["p2"]) == pytest.approx(-1.583402, abs=1e-6)
    assert d["d_s"] == pytest.approx(0.06762276, abs=1e-8)
    assert d["condition_number"] == pytest.approx(1.14479816, abs=1e-8)
    assert np.degrees(d["rotation_svd"]) == pytest.approx(-1.580993, abs=1e-6)
    assert np.degrees(d["rotation_qr"]) == pytest.approx(0.651180, abs=1e-6)
    assert np.degrees(d["rotation_qr_transposed"]) == pytest.approx(-3.644989, abs=1e-6)
    assert d["is_similarity"]


def test_affinity_is_the_jacobian_of_the_mapping_and_its_parameter_jacobian():
    rng = np.random.default_rng(31)
    h = 1e-6
    for _ in range(5):
        H = random_homography(rng)
        x = rng.uniform(-50, 50, 2)
        y, A, _ = affinity_at(H, x)
        fd = np.column_stack([(mapping(H, x + h * e) - mapping(H, x - h * e)) / (2 * h)
                              for e in np.eye(2)])
        np.testing.assert_allclose(A, fd, atol=1e-8)
        np.testing.assert_allclose(y, mapping(H, x), atol=1e-12)

        def params(Hv, x=x):
            _, A, _ = affinity_at(Hv.reshape(3, 3), x)
            return np.r_[A.ravel(order="F"), mapping(Hv.reshape(3, 3), x) - A @ x]
        fdH = np.column_stack([(params(H.ravel() + h * e) - params(H.ravel() - h * e)) / (2 * h)
                               for e in np.eye(9)])
        np.testing.assert_allclose(affinity_jacobian(H, x), fdH, atol=1e-6)


def _qr_positive(M):
    Q, R = np.linalg.qr(M)
    s = np.sign(np.diag(R))
    return Q * s, (R.T * s).T


def test_decomposition_recomposes_and_its_jacobian():
    rng = np.random.default_rng(3131)
    for _ in range(6):
        A = linalg.expm(rng.normal(0, 0.3, (2, 2)))
        d = decompose(A)
        np.testing.assert_allclose(d["B"], np.real(linalg.logm(A)), atol=1e-12)
        scale, r_svd, r_qr, r_qrt, p1, p2, p3, p4 = d["values"]
        np.testing.assert_allclose(linalg.expm(p1 * B1 + p2 * B2 + p3 * B3 + p4 * B4), A,
                                   atol=1e-12)
        assert scale == pytest.approx(np.exp(p1), rel=1e-12)
        assert scale**2 == pytest.approx(np.linalg.det(A), rel=1e-12)
        U, sv, Vt = np.linalg.svd(A)
        Rs = U @ Vt
        assert r_svd == pytest.approx(np.arctan2(Rs[1, 0], Rs[0, 0]), abs=1e-12)
        np.testing.assert_allclose(d["singular_values"], sv, rtol=1e-12)
        Q, S = _qr_positive(A)                            # A = R S (31.16)
        np.testing.assert_allclose(Q @ S, A, atol=1e-12)
        assert r_qr == pytest.approx(np.arctan2(Q[1, 0], Q[0, 0]), abs=1e-12)
        Q2, S2 = _qr_positive(A.T)                        # A = S Rᵀ (31.19)
        Rt = Q2.T
        np.testing.assert_allclose(S2.T @ Rt, A, atol=1e-12)
        assert r_qrt == pytest.approx(np.arctan2(Rt[1, 0], Rt[0, 0]), abs=1e-12)
        h = 1e-6
        fd = np.column_stack([
            (decompose(A + h * e.reshape(2, 2, order="F"))["values"]
             - decompose(A - h * e.reshape(2, 2, order="F"))["values"]) / (2 * h)
            for e in np.eye(4)])
        np.testing.assert_allclose(decomposition_jacobian(A, d["B"]), fd, atol=1e-7)


def test_corrected_shear_relations():
    for p in (0.05, 0.2236, 0.5):
        # (31.29)/(31.30) corrected: exp of the symmetric shear is cosh/sinh
        np.testing.assert_allclose(linalg.expm(p * B3), [[np.cosh(p), np.sinh(p)],
                                                         [np.sinh(p), np.cosh(p)]], atol=1e-14)
        A = linalg.expm(0.6 * p * B3 + 0.8 * p * B4)
        d = decompose(A)
        assert d["d_s"] == pytest.approx(p, rel=1e-12)
        assert d["condition_number"] == pytest.approx(np.exp(2 * p), rel=1e-12)   # not d_s²
    assert decompose(linalg.expm(0.05 * B4))["condition_number"] == pytest.approx(1.1052, abs=1e-4)


def test_normal_stereo_plane_and_condition_number():
    """(31.41)/(31.42): H = I + b nᵀ/Z0 gives A = [[1 + Z_X/Z0, Z_Y/Z0], [0, 1]] anywhere;
    (31.37) is exact; s = a = 1/3 gives cond 1.5, the similarity threshold."""
    Z0, ZX, ZY = 3.0, 1.0, 1.0
    H = np.eye(3) + np.outer([1.0, 0, 0], [ZX, ZY, -1.0]) / Z0
    out = local_affinity(H, [[0.0, 0.0], [0.4, -0.3]])["points"]
    for r in out:
        np.testing.assert_allclose(r["A"], [[1 + ZX / Z0, ZY / Z0], [0, 1]], atol=1e-14)
        assert r["decomposition"]["condition_number"] == pytest.approx(1.5, rel=1e-12)
        assert r["decomposition"]["is_similarity"]
    rng = np.random.default_rng(37)
    for s, a in rng.uniform(-0.4, 0.4, (5, 2)):
        t = np.hypot(a, s)
        c = 1 + (np.sqrt(4 * (1 + s) + t * t) + t) * t / (2 * (1 + s))
        assert np.linalg.cond(np.array([[1 + s, a], [0, 1]])) == pytest.approx(c, rel=1e-12)
    assert np.degrees(np.arctan2(np.sqrt(2), 3)) == pytest.approx(25.2394, abs=1e-4)
    r = local_affinity(H, [[0.0, 0.0]], similarity_threshold=1.4)["points"][0]
    assert not r["decomposition"]["is_similarity"]


def test_window_error_against_a_grid():
    rng = np.random.default_rng(9)
    for _ in range(3):
        H = random_homography(rng)
        H[2, :2] = rng.normal(0, 5e-3, 2)
        x = rng.uniform(-20, 20, 2)
        w = 15.0
        r = local_affinity(H, [x], window_half_width=w)["points"][0]["window"]
        y, A, _ = affinity_at(H, x)
        g = np.linspace(-w, w, 401)
        D = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
        Yh = (x + D) @ H[:, :2].T + H[:, 2]
        Y = Yh[:, :2] / Yh[:, 2:]
        err = np.linalg.norm(Y - y - D @ A.T, axis=1)
        assert r["max_error"] >= err.max() * (1 - 1e-9)
        assert r["max_error"] <= err.max() * (1 + 1e-3)
        assert err.max() <= r["bound"]
        for c, e in zip(r["corner_offsets"], r["corner_errors"], strict=True):
            np.testing.assert_allclose(e, mapping(H, x + c) - y - A @ c, atol=1e-10)
    with pytest.raises(DegenerateConfiguration) as info:
        local_affinity(H_SEED, [[30.0, 10.0]], window_half_width=1000.0)
    assert info.value.path == ("window", "half_width")


def test_covariances_by_monte_carlo():
    rng = np.random.default_rng(3100)
    x = np.array([30.0, 10.0])
    sd = np.sqrt([1e-6, 1e-6, 1e-3, 1e-6, 1e-6, 1e-3, 1e-10, 1e-10])
    L = rng.normal(size=(8, 8))
    C0 = L @ L.T / 8 + 0.2 * np.eye(8)
    C0 /= np.sqrt(np.outer(np.diag(C0), np.diag(C0)))
    S8 = C0 * np.outer(sd, sd)
    r = local_affinity(H_SEED, [x], covariance=S8)["points"][0]
    # the 8×8 form equals the 9×9 form with H33 exact
    S9 = np.zeros((9, 9))
    S9[:8, :8] = S8
    r9 = local_affinity(H_SEED, [x], covariance=S9)["points"][0]
    np.testing.assert_allclose(r["affine_covariance"], r9["affine_covariance"], rtol=1e-12)
    np.testing.assert_allclose(r["affine_jacobian"], affinity_jacobian(H_SEED, x)[:, :8],
                               rtol=1e-12, atol=1e-15)
    K = 2000
    D = rng.multivariate_normal(np.zeros(8), S8, size=K)
    aff, dec = [], []
    for dh in D:
        Hk = H_SEED + np.r_[dh, 0.0].reshape(3, 3)
        _, A, _ = affinity_at(Hk, x)
        aff.append(np.r_[A.ravel(order="F"), mapping(Hk, x) - A @ x])
        dec.append(decompose(A)["values"])
    aff, dec = np.array(aff), np.array(dec)
    truth_aff = np.r_[np.array(r["A"]).ravel(order="F"), np.array(r["affine"])[:, 2]]
    truth_dec = np.array([r["decomposition"][k] for k in ("scale", "rotation_svd",
                                                          "rotation_qr",
                                                          "rotation_qr_transposed", "p1",
                                                          "p2", "p3", "p4")])
    for X, C, t in ((aff, r["affine_covariance"], truth_aff),
                    (dec, r["decomposition_covariance"], truth_dec)):
        for check in (whitened_scatter_test(X, C), covariance_lr_test(X, C),
                      bias_test(X, t, C)):
            assert check.accepted, str(check)
    st = r["shear_test"]
    P = np.array([r["decomposition"]["p3"], r["decomposition"]["p4"]])
    Cp = np.asarray(r["decomposition_covariance"])[6:8, 6:8]
    assert st["statistic"] == pytest.approx(P @ np.linalg.solve(Cp, P), rel=1e-9)


def test_errors_and_mirroring():
    with pytest.raises(DegenerateConfiguration) as info:
        local_affinity([[1, 2, 3], [2, 4, 6], [0, 0, 1]], [[0, 0]])
    assert info.value.path == ("homography",)
    H = np.array([[1.0, 0, 0], [0, 1, 0], [0.01, 0, 1]])
    with pytest.raises(DegenerateConfiguration) as info:
        local_affinity(H, [[0, 0], [-100.0, 3.0]])
    assert info.value.path == ("points", 1)
    mirror = np.diag([-1.0, 1.0, 1.0])
    with pytest.raises(DegenerateConfiguration, match="det A"):
        local_affinity(mirror, [[1, 1]])
    r = local_affinity(mirror, [[1, 1]], decompose_affinity=False)["points"][0]
    np.testing.assert_allclose(r["A"], [[-1, 0], [0, 1]])
    with pytest.raises(DegenerateConfiguration, match="logarithm"):
        local_affinity(np.diag([-1.0, -1.0, 1.0]), [[1, 1]])     # rotation by π
    with pytest.raises(InvalidInput) as info:
        local_affinity(H_SEED, [[0, 0]], covariance=np.eye(6))
    assert info.value.path == ("covariance",)
    with pytest.raises(InvalidCovariance):
        local_affinity(H_SEED, [[0, 0]], covariance=-np.eye(9))
    with pytest.raises(InvalidInput):
        local_affinity(H_SEED, [[0, 0, 1]])
