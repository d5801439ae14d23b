"""Relative pose from affine correspondences (seed ch. 29, corrected Jacobians) and zero-baseline
detection (seed ch. 37): the constraint Jacobians against central differences (and the printed
ones failing), exact recovery on synthetic plane scenes whose affinities come from numerical
differentiation of the ray–plane–camera mapping, Monte Carlo calibration of both models,
the zero-baseline test, the minimal case, pixel coordinates, and OpenCV's five-point solver."""

import cv2
import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from engine.covariance import ObservationCovariance
from engine.errors import (
    DegenerateConfiguration,
    InvalidCovariance,
    InvalidInput,
    NotEnoughObservations,
    RankDeficient,
)
from engine.groups import Groups
from engine.manifolds import ParameterSpace, Rotation3, UnitVector, skew, tangent_basis
from engine.models import relative_pose as rp
from engine.models.relative_pose.affine_epipolar import _general_block
from engine.models.relative_pose.cheirality import _resolve_fourfold
from engine.models.relative_pose.rotation_only import _rotation_block
from tests.montecarlo import bias_test, covariance_lr_test, mean_variance_factor_test

R_TRUE = Rotation.from_rotvec([0.05, -0.12, 0.03]).as_matrix()
B_TRUE = np.array([1.0, 0.1, 0.05]) / np.linalg.norm([1.0, 0.1, 0.05])
SIG = np.r_[[2e-4] * 4, [1e-3] * 4]          # points (normalised), affinity entries


def _map(x1, R, B, normal, d):
    """Image-1 point → 3D point on the plane nᵀX = d along its ray → image 2 of X₂ = R(X − B)."""
    ray = np.r_[x1, 1.0]
    X = ray * d / (normal @ ray)
    q = R @ (X - B)
    return q[:2] / q[2]


def scene(n, rng, R=R_TRUE, b=B_TRUE, baseline=1.0, spread=0.5):
    """Points 4–8 in front of camera 1 with random local planes; the affinity by central
    differences (step 1e-5) of the explicit mapping (independent of the engine's formulas)."""
    B = baseline * b
    x1 = rng.uniform(-spread, spread, (n, 2))
    depth = rng.uniform(4, 8, n)
    normals = rng.normal(size=(n, 3))
    normals[:, 2] -= 2.5
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    x2, A = np.empty((n, 2)), np.empty((n, 2, 2))
    for i in range(n):
        X = np.r_[x1[i], 1.0] * depth[i]
        d = normals[i] @ X
        x2[i] = _map(x1[i], R, B, normals[i], d)
        for k in range(2):
            e = np.zeros(2)
            e[k] = 1e-5
            A[i, :, k] = (_map(x1[i] + e, R, B, normals[i], d)
                          - _map(x1[i] - e, R, B, normals[i], d)) / 2e-5
    return x1, x2, A


def observations(x1, x2, A):
    """[x₁, y₁, x₂, y₂, a₁₁, a₂₁, a₁₂, a₂₂] per correspondence."""
    return np.c_[x1, x2, A.transpose(0, 2, 1).reshape(len(x1), 4)]


def split(Y):
    return Y[:, :2], Y[:, 2:4], Y[:, 4:].reshape(-1, 2, 2).transpose(0, 2, 1)


def diag_cov(n, sig=SIG):
    return ObservationCovariance("diagonal", 8 * n, sigmas=np.tile(sig, n))


def fit(Y, sig=SIG, **kw):
    return rp.fit_relative_pose(*split(Y), diag_cov(len(Y), sig), **kw)


def pose_of(result):
    x = result.extras["ambient_parameters"]
    return x[:9].reshape(3, 3), x[9:12]


def angle(R1, R2):
    return Rotation.from_matrix(R1 @ R2.T).magnitude()


# -- the constraints and their Jacobians -----------------------------------------------------

def test_the_affine_epipolar_constraints_vanish_on_a_plane_scene_only_with_a_not_its_transpose():
    x1, x2, A = scene(6, np.random.default_rng(1))
    Y = observations(x1, x2, A)
    p = np.r_[R_TRUE.ravel(), B_TRUE]
    assert np.max(np.abs(rp.affine_constraints(p, Y))) < 1e-9
    wrong = observations(x1, x2, A.transpose(0, 2, 1))
    assert np.max(np.abs(rp.affine_constraints(p, wrong)[:, :2])) > 1e-3
    # pure rotation: the rotation-only constraints vanish, and the E-constraints for any b
    x1, x2, A = scene(6, np.random.default_rng(2), baseline=0.0)
    Y = observations(x1, x2, A)
    assert np.max(np.abs(rp.rotation_constraints(R_TRUE, Y))) < 1e-9
    for b in np.eye(3):
        assert np.max(np.abs(rp.affine_constraints(np.r_[R_TRUE.ravel(), b], Y))) < 1e-9


def _noisy_state(seed=3):
    rng = np.random.default_rng(seed)
    x1, x2, A = scene(5, rng)
    Y = observations(x1, x2, A) + rng.normal(size=(5, 8)) * 0.01   # off the constraint surface
    R = Rotation.from_rotvec([0.3, -0.2, 0.4]).as_matrix()
    b = np.array([0.6, -0.3, 0.74])
    return Y, R, b / np.linalg.norm(b)


def _central(f, x0, h=1e-6):
    cols = []
    for k in range(len(x0)):
        e = np.zeros(len(x0))
        e[k] = h
        cols.append((f(x0 + e) - f(x0 - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_observation_jacobians_match_central_differences():
    Y, R, b = _noisy_state()
    p = np.r_[R.ravel(), b]
    for i in range(len(Y)):
        def g_aff(y, i=i):
            Z = Y.copy()
            Z[i] = y
            return rp.affine_constraints(p, Z)[i]

        def g_rot(y, i=i):
            Z = Y.copy()
            Z[i] = y
            return rp.rotation_constraints(R, Z)[i]

        np.testing.assert_allclose(rp.affine_jacobian_y(p, Y)[i], _central(g_aff, Y[i]),
                                   atol=1e-7, rtol=1e-7)
        np.testing.assert_allclose(rp.rotation_jacobian_y(R, Y)[i], _central(g_rot, Y[i]),
                                   atol=1e-7, rtol=1e-7)


def test_pose_jacobian_is_the_corrected_29_146_and_the_printed_one_is_wrong():
    Y, R, b = _noisy_state()
    p = np.r_[R.ravel(), b]
    Jb = tangent_basis(b)

    def c_of(t):               # t = [δb (2), δr (3)] in the seed's order
        Rn = Rotation.from_rotvec(t[2:]).as_matrix() @ R
        bn = b + Jb @ t[:2]
        return rp.affine_constraints(np.r_[Rn.ravel(), bn / np.linalg.norm(bn)], Y)

    D = rp.affine_jacobian_pose(p, Y)
    np.testing.assert_allclose(D, _central(c_of, np.zeros(5)), atol=1e-7, rtol=1e-7)
    # the printed Algorithm 6 lines 13/14: Sᵀ(R z) and E Sᵀ(z) instead of Sᵀ(Rᵀ z), E S(z)
    n = len(Y)
    x = np.c_[Y[:, :2], np.ones(n)]
    z = np.c_[Y[:, 2:4], np.ones(n)]
    E = skew(b) @ R.T
    X = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    X[:, :2, 2] = x[:, :2]
    printed_b = np.array([X[i].T @ skew(R @ z[i]).T for i in range(n)])
    printed_r = np.array([X[i].T @ E @ skew(z[i]).T for i in range(n)])
    right_b = np.array([X[i].T @ skew(R.T @ z[i]).T for i in range(n)])
    right_r = np.array([X[i].T @ E @ skew(z[i]) for i in range(n)])
    assert np.max(np.abs(printed_b - right_b)) > 0.1
    assert np.max(np.abs(printed_r - right_r)) > 0.1


def test_rotation_only_jacobian_and_the_solver_products_match_central_differences():
    Y, R, b = _noisy_state(4)

    def g_of(t):
        return rp.rotation_constraints(Rotation.from_rotvec(t).as_matrix() @ R, Y)

    np.testing.assert_allclose(rp.rotation_jacobian_r(R, Y), _central(g_of, np.zeros(3)),
                               atol=1e-7, rtol=1e-7)
    # what the Gauss–Helmert solver multiplies: ∂g/∂x (ambient) · ∂x/∂δ, through the pixel map
    K1 = np.array([[800.0, 0.5, 320.0], [0.0, 780.0, 240.0], [0.0, 0.0, 1.0]])
    K2 = np.array([[650.0, 0.0, 300.0], [0.0, 660.0, 250.0], [0.0, 0.0, 1.0]])
    Yp = np.c_[Y[:, :2] @ K1[:2, :2].T + K1[:2, 2], Y[:, 2:4] @ K2[:2, :2].T + K2[:2, 2],
               (K2[:2, :2] @ split(Y)[2] @ np.linalg.inv(K1[:2, :2])).transpose(0, 2, 1)
               .reshape(-1, 4)]
    C = rp.correspondences(*split(Yp), K1, K2)
    np.testing.assert_allclose(C.normalised(C.Y), Y, atol=1e-12)
    cov = diag_cov(len(Y))
    space = ParameterSpace([Rotation3(), UnitVector(3)])
    blk = _general_block(C, cov)
    p = np.r_[R.ravel(), b]

    def c_tan(t):
        return blk.constraint(space.plus(p, t), C.Y)

    np.testing.assert_allclose(blk.jacobian_x(p, C.Y) @ space.ambient_jacobian(p),
                               _central(c_tan, np.zeros(5)), atol=1e-7, rtol=1e-7)
    for i in range(len(Y)):
        def c_y(y, i=i):
            Z = C.Y.copy()
            Z[i] = y
            return blk.constraint(p, Z)[i]
        np.testing.assert_allclose(blk.jacobian_y(p, C.Y)[i], _central(c_y, C.Y[i], h=1e-4),
                                   atol=1e-7, rtol=1e-6)
    rblk = _rotation_block(C, cov)
    rspace = ParameterSpace([Rotation3()])
    np.testing.assert_allclose(rblk.jacobian_x(R.ravel(), C.Y) @ rspace.ambient_jacobian(R.ravel()),
                               _central(lambda t: rblk.constraint(rspace.plus(R.ravel(), t), C.Y),
                                        np.zeros(3)), atol=1e-7, rtol=1e-7)


# -- estimates -------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [2, 3, 8])
def test_exact_correspondences_give_the_true_pose(n):
    x1, x2, A = scene(n, np.random.default_rng(10 + n))
    r = fit(observations(x1, x2, A))
    R, b = pose_of(r)
    assert r.geometry.accepted_model == "general"
    assert angle(R, R_TRUE) < 1e-7 and np.arccos(min(1.0, b @ B_TRUE)) < 1e-7
    assert r.variance_factor.redundancy == 3 * n - 5
    assert r.variance_factor.omega < 1e-8
    assert len(r.diagnostics.redundancy) == n          # one 3-dim group per correspondence
    np.testing.assert_allclose(np.sum(r.diagnostics.redundancy), 3 * n - 5, atol=1e-8)
    geo = r.geometry
    E = np.reshape(geo["essential_matrix"]["matrix"].value, (3, 3))
    np.testing.assert_allclose(E, skew(B_TRUE) @ R_TRUE.T, atol=1e-7)
    np.testing.assert_allclose(geo["translation"]["direction"].value, -R_TRUE @ B_TRUE,
                               atol=1e-7)
    C5 = geo["pose"].covariance
    assert C5.shape == (5, 5) and np.linalg.eigvalsh(C5)[0] > 0
    assert geo["pose"]["in_front"].all()
    assert r.geometry.zero_baseline_test["accepted"] is False


def test_two_noisy_correspondences_recover_the_pose_within_their_precision():
    rng = np.random.default_rng(21)
    x1, x2, A = scene(2, rng)
    Y = observations(x1, x2, A) + rng.normal(size=(2, 8)) * SIG
    r = fit(Y)
    R, b = pose_of(r)
    C5 = r.geometry["pose"].covariance
    e = np.r_[Rotation.from_matrix(R @ R_TRUE.T).as_rotvec(), tangent_basis(b).T @ B_TRUE]
    # the error in the tangent coordinates of the estimate: Mahalanobis within χ²₅(0.999)
    e[3:] = -e[3:]
    assert e @ np.linalg.solve(C5, e) < stats.chi2.isf(0.001, 5)
    assert r.variance_factor.redundancy == 1
    assert r.geometry.start["alternatives"] == []


def test_one_correspondence_is_refused():
    x1, x2, A = scene(2, np.random.default_rng(5))
    with pytest.raises(NotEnoughObservations) as err:
        fit(observations(x1, x2, A)[:1])
    assert err.value.path == ("correspondences",)


def test_monte_carlo_calibration_of_the_general_model():
    """K = 100 samples, I = 6: empirical vs reported covariance of [δr, δb] (Box-corrected LR
    test), bias, and the mean variance factor."""
    rng = np.random.default_rng(2024)
    x1, x2, A = scene(6, rng)
    Y0 = observations(x1, x2, A)
    Jb = tangent_basis(B_TRUE)
    X, vf, covs = [], [], []
    for _ in range(100):
        r = fit(Y0 + rng.normal(size=Y0.shape) * SIG, model="general")
        R, b = pose_of(r)
        X.append(np.r_[Rotation.from_matrix(R @ R_TRUE.T).as_rotvec(), Jb.T @ b])
        vf.append(r.variance_factor.estimate)
        # the reported 5×5 covariance, with δb taken in the basis of the true baseline
        J = np.eye(5)
        J[3:, 3:] = Jb.T @ r.geometry["pose"]["baseline_tangent_basis"]
        covs.append(J @ r.geometry["pose"].covariance @ J.T)
    X = np.array(X)
    Sigma = np.mean(covs, axis=0)
    ratio = X.std(axis=0, ddof=1) / np.sqrt(np.diag(Sigma))
    assert np.all((ratio > 0.75) & (ratio < 1.3)), ratio
    assert covariance_lr_test(X, Sigma).accepted
    assert bias_test(X, np.zeros(5), Sigma).accepted
    assert mean_variance_factor_test(np.array(vf), 3 * 6 - 5).accepted


def test_zero_baseline_is_detected_and_the_rotation_only_model_is_calibrated():
    """Pure rotation: the test accepts b = 0 (false alarms binomial at α = 0.001), the rotation
    matches the truth, the reported rotation covariance matches the scatter; a scene with a
    baseline rejects b = 0 by orders of magnitude."""
    rng = np.random.default_rng(77)
    x1, x2, A = scene(5, rng, baseline=0.0)
    Y0 = observations(x1, x2, A)
    X, vf, covs, accepted = [], [], [], 0
    for _ in range(80):
        r = fit(Y0 + rng.normal(size=Y0.shape) * SIG)
        accepted += r.geometry.accepted_model == "rotation_only"
        if r.geometry.accepted_model != "rotation_only":
            continue
        assert r.geometry.baseline_status["determinable"] is False
        assert r.parameter_names == ["rx", "ry", "rz"]
        R = r.extras["ambient_parameters"].reshape(3, 3)
        X.append(Rotation.from_matrix(R @ R_TRUE.T).as_rotvec())
        vf.append(r.variance_factor.estimate)
        covs.append(r.covariance_theoretical)
        t = r.geometry.zero_baseline_test
        assert t["degrees_of_freedom"] == 6 * 5 - 3 and t["accepted"]
        assert t["critical_value"] == pytest.approx(stats.chi2.isf(0.001, 27))
    assert accepted >= 78                  # P(≥ 3 false alarms of 80 at α = 0.001) ≈ 1e-4
    X = np.array(X)
    Sigma = np.mean(covs, axis=0)
    assert np.all(np.abs(X.mean(axis=0)) < 4 * np.sqrt(np.diag(Sigma) / len(X)))
    assert covariance_lr_test(X, Sigma).accepted
    assert mean_variance_factor_test(np.array(vf), 27).accepted
    # the seed's indicator: three ≈ 0 singular values of the linear constraint matrix
    sv = r.geometry.linear_constraints["singular_values"]
    assert np.all(sv[-3:] < 1e-2) and sv[-4] > 0.05
    # a general scene: Ω₀ far beyond the critical value
    x1, x2, A = scene(5, rng)
    g = fit(observations(x1, x2, A) + rng.normal(size=(5, 8)) * SIG)
    t = g.geometry.zero_baseline_test
    assert g.geometry.accepted_model == "general" and not t["accepted"]
    assert t["statistic"] > 100 * t["critical_value"]
    sv = g.geometry.linear_constraints["singular_values"]
    assert sv[-2] > 1e-2 > sv[-1]


def test_small_baseline_below_the_noise_is_not_determinable_but_forcing_the_model_works():
    rng = np.random.default_rng(8)
    x1, x2, A = scene(5, rng, baseline=1e-5)
    Y = observations(x1, x2, A) + rng.normal(size=(5, 8)) * SIG
    auto = fit(Y)
    assert auto.geometry.accepted_model == "rotation_only"
    forced = fit(Y, model="rotation_only")
    np.testing.assert_allclose(forced.values, auto.values)
    exact = observations(*scene(5, np.random.default_rng(3), baseline=0.0))
    with pytest.raises((DegenerateConfiguration, RankDeficient)) as err:
        fit(exact, model="general")           # every b fits: no baseline, parallel rays
    assert err.value.path[0] in ("correspondences", "parameters")
    assert fit(exact).geometry.accepted_model == "rotation_only"
    big = fit(observations(*scene(5, rng)), model="general")
    assert big.geometry.zero_baseline_test is None
    assert big.geometry.accepted_model == "general"


def test_pixel_coordinates_give_the_same_pose_and_covariance():
    rng = np.random.default_rng(9)
    x1, x2, A = scene(6, rng)
    Y = observations(x1, x2, A) + rng.normal(size=(6, 8)) * SIG
    ref = fit(Y)
    K1 = np.array([[800.0, 0.0, 320.0], [0.0, 760.0, 240.0], [0.0, 0.0, 1.0]])
    K2 = np.array([[700.0, 0.0, 300.0], [0.0, 700.0, 250.0], [0.0, 0.0, 1.0]])
    M1, M2 = K1[:2, :2], K2[:2, :2]
    p1 = Y[:, :2] @ M1.T + K1[:2, 2]
    p2 = Y[:, 2:4] @ M2.T + K2[:2, 2]
    Ap = M2 @ split(Y)[2] @ np.linalg.inv(M1)
    T = np.zeros((8, 8))                                 # pixel = T · normalised (+ shift)
    T[:2, :2], T[2:4, 2:4] = M1, M2
    # vec(Ap) = vec(M2 A M1⁻¹) = (M1⁻ᵀ ⊗ M2) vec A (column-wise), computed by brute force
    for k in range(4):
        e = np.zeros(4)
        e[k] = 1.0
        Ek = e.reshape(2, 2).T
        T[4:, 4 + k] = (M2 @ Ek @ np.linalg.inv(M1)).T.ravel()
    S = T @ np.diag(SIG ** 2) @ T.T
    cov = ObservationCovariance("blocks", 48, blocks={8: np.repeat(S[None], 6, axis=0)},
                                groups=Groups.uniform(6, 8))
    pix = rp.fit_relative_pose(p1, p2, Ap, cov, K1=K1, K2=K2)
    np.testing.assert_allclose(pix.values, ref.values, atol=1e-9)
    np.testing.assert_allclose(pix.covariance_theoretical, ref.covariance_theoretical,
                               rtol=1e-6, atol=1e-14)
    assert pix.variance_factor.omega == pytest.approx(ref.variance_factor.omega, rel=1e-6)


def test_the_fourfold_ambiguity_is_resolved_by_cheirality():
    x1, x2, A = scene(6, np.random.default_rng(12))
    Y = observations(x1, x2, A)
    Rt = R_TRUE @ (2 * np.outer(B_TRUE, B_TRUE) - np.eye(3))
    E = skew(B_TRUE) @ R_TRUE.T
    for R0, b0 in ((R_TRUE, -B_TRUE), (Rt, B_TRUE), (Rt, -B_TRUE)):
        assert np.allclose(np.abs(skew(b0) @ R0.T), np.abs(E))      # the same E up to sign
        score, R, b = _resolve_fourfold(R0, b0, Y)
        assert score == 6 and angle(R, R_TRUE) < 1e-12 and b @ B_TRUE > 1 - 1e-12
    lam = rp.depths(R_TRUE, B_TRUE, Y)
    X = np.c_[Y[:, :2], np.ones(6)] * lam[:, :1]
    q = (X - B_TRUE) @ R_TRUE.T
    np.testing.assert_allclose(q[:, :2] / q[:, 2:], Y[:, 2:4], atol=1e-9)


def test_opencv_five_point_agrees_on_exact_data_and_needs_more_correspondences():
    rng = np.random.default_rng(13)
    x1, x2, A = scene(12, rng)
    E_cv, _ = cv2.findEssentialMat(x1, x2, np.eye(3), method=cv2.LMEDS)
    _, R_cv, t_cv, _ = cv2.recoverPose(E_cv[:3], x1, x2, np.eye(3))
    ours = fit(observations(x1, x2, A)[:2])                # two affine correspondences suffice
    R, b = pose_of(ours)
    assert angle(R_cv, R_TRUE) < 1e-6
    assert angle(R, R_cv) < 1e-6
    np.testing.assert_allclose(t_cv.ravel(), -R @ b, atol=1e-6)
    assert ours.covariance_theoretical.shape == (6, 6)
    # the five-point solver gives nothing from four points (ours: two affine correspondences)
    assert cv2.findEssentialMat(x1[:4], x2[:4], np.eye(3), method=cv2.LMEDS)[0] is None


def test_bad_input_is_named():
    x1, x2, A = scene(3, np.random.default_rng(14))
    cov = diag_cov(3)
    A_bad = A.copy()
    A_bad[1] = [[1.0, 2.0], [0.5, 1.0]]
    with pytest.raises(InvalidInput) as err:
        rp.fit_relative_pose(x1, x2, A_bad, cov)
    assert err.value.path == ("correspondences", 1, "affinity")
    with pytest.raises(InvalidInput) as err:
        rp.fit_relative_pose(x1, [[0, 0, 1], *x2[1:].tolist()], A, cov)
    assert err.value.path == ("correspondences", 0, "point2")
    with pytest.raises(InvalidInput) as err:
        rp.fit_relative_pose(x1, x2, A, cov, K1=[[1, 0, 0], [0, 1, 0], [1, 0, 1]])
    assert err.value.path == ("K1",)
    with pytest.raises(InvalidInput) as err:
        rp.fit_relative_pose(x1, x2, A, diag_cov(2))
    assert err.value.path == ("covariance",)
    with pytest.raises(InvalidCovariance) as err:
        rp.correspondence_covariance(3, sigma_point=1e-3, sigma_affinity=1e-3,
                                     affinity=[None, None, -np.eye(4)])
    assert err.value.path == ("correspondences", 2, "affinity_covariance")
    with pytest.raises(InvalidInput) as err:
        rp.correspondence_covariance(2, sigma_point=1e-3)
    assert err.value.path == ("correspondences", 0, "affinity_covariance")
    full = rp.correspondence_covariance(2, blocks=[np.diag(SIG ** 2), None],
                                        point1=[None, 4 * np.eye(2)], sigma_point=0.5,
                                        sigma_affinity=0.1)
    S = full.group_blocks(Groups.uniform(2, 8))[8]
    np.testing.assert_allclose(S[0], np.diag(SIG ** 2))
    np.testing.assert_allclose(np.diag(S[1]), [4, 4, 0.25, 0.25, 0.01, 0.01, 0.01, 0.01])
