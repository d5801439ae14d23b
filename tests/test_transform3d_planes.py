"""Plane pairs as correspondences of the spatial transformations (seed ch. 19.5 and ch. 21,
corrected): exact recovery from planes alone and mixed with points, agreement with an
independent maximum-likelihood solution (scipy least_squares on rotation vector, translation
and scale), the several-block Gauss–Helmert solver against the one-block one, finite
differences of the plane constraints' Jacobians, Monte Carlo calibration with noisy planes
(source fixed and observed), the degeneracies and the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import stats
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from app.main import app
from app.routers.transform3d import EXAMPLE_PLANES
from engine.covariance import build_covariance
from engine.errors import DegenerateConfiguration, InvalidInput
from engine.gauss_helmert import fit_gauss_helmert, fit_gauss_helmert_blocks
from engine.groups import Groups
from engine.models.transform3d import (
    AffinePlaneConstraints,
    PlaneConstraints,
    fit_transform3d,
    model_for,
)
from engine.models.transforms_common import fit_transform, pair_covariance
from engine.observation_block import ObservationBlock

RV = np.array([0.4, -1.2, 0.7])
R_TRUE = Rotation.from_rotvec(RV).as_matrix()
T_TRUE = np.array([3.0, -4.0, 5.0])
LAM = 1.7
SRC = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.5], [10.0, 8.0, 1.2], [0.0, 8.0, 0.3],
                [5.0, 4.0, 6.0]]) + 20.0
_N = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.2], [0.1, 1.0, 0.0], [0.6, -0.5, 0.6],
               [-0.3, 0.7, 0.65], [0.5, 0.5, -0.7]])
NORMALS = _N / np.linalg.norm(_N, axis=1, keepdims=True)
PLANES = np.c_[NORMALS, [21.0, 25.0, -3.0, 18.0, 9.0, -12.0]]


def lam_of(kind):
    return LAM if kind == "similarity" else 1.0


def map_points(kind, P):
    return lam_of(kind) * P @ R_TRUE.T + T_TRUE


def map_planes(kind, A):
    """n' = R n, d' = λ d + n'·τ (plane n·x = d under x' = λ R x + τ)."""
    n = A[:, :3] @ R_TRUE.T
    return np.c_[n, lam_of(kind) * A[:, 3] + n @ T_TRUE]


def tangent_basis(n):
    q1 = np.cross(n, [0.3, 0.5, 0.8])
    q1 /= np.linalg.norm(q1)
    return np.c_[q1, np.cross(n, q1)]


def plane_cov(A, C3):
    """4×4 covariances [n, d] from 3×3 covariances of (two tangent coordinates, d)."""
    out = []
    for a, c in zip(A, C3, strict=True):
        J = np.zeros((4, 3))
        J[:3, :2] = tangent_basis(a[:3])
        J[3, 2] = 1.0
        out.append(J @ c @ J.T)
    return np.array(out)


def noisy_planes(rng, A, C3):
    out = []
    for a, c in zip(A, C3, strict=True):
        e = np.linalg.cholesky(c) @ rng.normal(size=3)
        n = a[:3] + tangent_basis(a[:3]) @ e[:2]
        out.append(np.r_[n / np.linalg.norm(n), a[3] + e[2]])
    return np.array(out)


def random_c3(rng, k, s_n, s_d):
    out = []
    for _ in range(k):
        M = rng.normal(size=(3, 3)) * 0.3 + np.eye(3)
        out.append(np.diag([s_n, s_n, s_d]) @ (M @ M.T) @ np.diag([s_n, s_n, s_d]))
    return np.array(out)


def iso(n, sigma):
    return build_covariance(n * 3, Groups.uniform(n, 3), sigma=sigma)


def rotation_of(r):
    return r.extras["ambient_parameters"][:9].reshape(3, 3)


def deviation(r, kind):
    dr = Rotation.from_matrix(rotation_of(r) @ R_TRUE.T).as_rotvec()
    return np.r_[dr, r.values[3:6] - T_TRUE, [r.values[6] - LAM] if kind == "similarity"
                 else []]


@pytest.mark.parametrize("kind", ["rigid", "similarity"])
@pytest.mark.parametrize("n_points", [0, 1, 3])
@pytest.mark.parametrize("source_observed", [False, True])
def test_exact_recovery(kind, n_points, source_observed):
    A = PLANES[:3 if kind == "rigid" and n_points == 0 else 5]
    C = plane_cov(A, np.tile(np.diag([1e-6, 1e-6, 1e-4]), (len(A), 1, 1)))
    S = SRC[:n_points]
    r = fit_transform3d(model_for(kind), S, map_points(kind, S),
                        iso(n_points, 0.01) if source_observed and n_points else None,
                        iso(n_points, 0.01) if n_points else None,
                        planes_source=A, planes_target=map_planes(kind, A),
                        planes_source_covariance=C if source_observed else None,
                        planes_target_covariance=C)
    np.testing.assert_allclose(rotation_of(r), R_TRUE, atol=1e-10)
    np.testing.assert_allclose(r.values[3:6], T_TRUE, atol=1e-9)
    if kind == "similarity":
        assert abs(r.values[6] - LAM) < 1e-10
    assert r.variance_factor.omega < 1e-12
    assert r.diagnostics.groups.n_groups == n_points + len(A)
    assert r.fitted.size == 6 * n_points + 8 * len(A)
    assert r.variance_factor.redundancy == 3 * (n_points + len(A)) - (7 if kind ==
                                                                      "similarity" else 6)


def assert_calibrated(vf, redundancy, dev, C):
    """The three Monte Carlo tests of seed 6.3.3 at α = 0.001: mean σ̂0², whitened scatter of the
    deviations from the truth, and bias."""
    K, U = dev.shape
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], K * redundancy) / (K * redundancy)
    assert lo < np.mean(vf) < hi
    z = np.linalg.solve(np.linalg.cholesky(C), dev.T)
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], U * K)
    assert lo < np.sum(z * z) < hi
    bias = dev.mean(axis=0)
    assert K * bias @ np.linalg.solve(C, bias) < stats.chi2.ppf(0.999, U)


def test_agrees_with_an_independent_maximum_likelihood_solution():
    """Source fixed: the ML estimate minimises Σ|v_i|²_Σ over the points plus, per target plane,
    [a; e]ᵀ C⁻¹ [a; e] with a the gnomonic tangent coordinates of the predicted normal R n_s at
    the observed one (the fitted normal is n_obs + Q a ∥ R n_s) and e the distance residual."""
    rng = np.random.default_rng(21)
    kind = "similarity"
    S, A = SRC[:3], PLANES
    C3 = random_c3(rng, len(A), 2e-3, 0.02)
    Tn = map_points(kind, S) + rng.normal(0, 0.01, S.shape)
    At = noisy_planes(rng, map_planes(kind, A), C3)
    r = fit_transform3d(model_for(kind), S, Tn, None, iso(3, 0.01), planes_source=A,
                        planes_target=At, planes_target_covariance=plane_cov(At, C3))
    Wc = [np.linalg.cholesky(np.linalg.inv(c)).T for c in C3]

    def res(p):
        R = Rotation.from_rotvec(p[:3]).as_matrix()
        out = [((p[6] * S @ R.T + p[3:6]) - Tn).ravel() / 0.01]
        for a, at, w in zip(A, At, Wc, strict=True):
            m = R @ a[:3]
            Q = tangent_basis(at[:3])
            tang = Q.T @ m / (at[:3] @ m)
            out.append(w @ np.r_[tang, p[6] * a[3] + m @ p[3:6] - at[3]])
        return np.concatenate(out)

    ls = least_squares(res, np.r_[RV, T_TRUE, LAM], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(r.values[:3], ls.x[:3], atol=1e-8)
    np.testing.assert_allclose(r.values[3:], ls.x[3:], atol=1e-7)
    assert abs(r.variance_factor.omega - 2 * ls.cost) < 1e-8 * max(1.0, 2 * ls.cost)
    # Gauss–Newton covariance of the independent solution: its rotation coordinates are the
    # rotation vector, ours the left small rotation; the marginal of (τ, λ) is the same
    J = ls.jac
    Cls = np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(r.covariance_theoretical[3:, 3:], Cls[3:, 3:], rtol=1e-5)


def test_several_blocks_equal_one_block():
    """The stacked quasi Gauss–Markov model: the point pairs split into two blocks give the
    one-block estimate, diagnostics and fitted values."""
    model = model_for("similarity")
    rng = np.random.default_rng(3)
    S = SRC + rng.normal(0, 0.01, SRC.shape)
    T = map_points("similarity", SRC) + rng.normal(0, 0.01, SRC.shape)
    one = fit_transform(model, S, T, iso(5, 0.01), iso(5, 0.01))
    ms, mt = model.m_s, model.m_t
    x0 = one.extras["ambient_parameters"] + 1e-3 * np.r_[np.zeros(9), 1, 1, 1, 0.0]

    def blk(rows):
        def g(x, Y):
            return model.apply(x, Y[:, :3] - ms) - (Y[:, 3:] - mt)

        def gx(x, Y):
            return model.jacobian_x(x, Y[:, :3] - ms)

        def gy(x, Y):
            Jp = model.jacobian_p(x, Y[:, :3] - ms)
            return np.concatenate([Jp, -np.broadcast_to(np.eye(3), Jp.shape)], axis=2)

        k = len(rows)
        cov = pair_covariance(np.tile(1e-4 * np.eye(3), (k, 1, 1)),
                              np.tile(1e-4 * np.eye(3), (k, 1, 1)))
        return ObservationBlock(g, gx, gy, np.c_[S[rows], T[rows]], cov)

    two = fit_gauss_helmert_blocks([blk([0, 1]), blk([2, 3, 4])], x0, space=model.space(),
                                   parameter_names=list(model.parameter_names))
    single = fit_gauss_helmert(blk(range(5)).constraint, blk(range(5)).jacobian_x,
                               blk(range(5)).jacobian_y, x0, np.c_[S, T],
                               covariance=blk(range(5)).covariance, space=model.space(),
                               parameter_names=list(model.parameter_names))
    for r in (two, single):
        np.testing.assert_allclose(r.values, one.values, atol=1e-10)
        np.testing.assert_allclose(r.covariance_theoretical, one.covariance_theoretical,
                                   rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(r.fitted, one.fitted, atol=1e-10)
    d1 = one.diagnostics
    d2 = two.diagnostics
    np.testing.assert_allclose(d2.test_statistic, d1.test_statistic, rtol=1e-7)
    np.testing.assert_allclose(d2.redundancy, d1.redundancy, rtol=1e-7)


@pytest.mark.parametrize("kind", ["rigid", "similarity"])
def test_plane_jacobians_by_finite_differences(kind):
    rng = np.random.default_rng(7)
    model = model_for(kind)
    model.m_s, model.m_t = np.array([1.0, -2.0, 0.5]), np.array([3.0, 0.2, -1.0])
    R = Rotation.from_rotvec([0.2, 0.5, -0.3]).as_matrix()
    x = np.r_[R.ravel(), [0.7, -0.4, 1.1]] if kind == "rigid" else np.r_[R.ravel(),
                                                                         [0.7, -0.4, 1.1], 1.3]
    L = np.c_[PLANES[:4], map_planes(kind, PLANES[:4])]
    pc = PlaneConstraints(model, L)
    Y = L + rng.normal(0, 0.05, L.shape)          # off the unit sphere as well
    h = 1e-6
    Jx = pc.jacobian_x(x, Y)
    for k in range(x.size):                       # ambient (R entries need not stay orthogonal)
        e = np.zeros(x.size)
        e[k] = h
        np.testing.assert_allclose(Jx[:, :, k], (pc.constraint(x + e, Y) - pc.constraint(
            x - e, Y)) / (2 * h), atol=1e-7)
    Jy = pc.jacobian_y(x, Y)
    for k in range(8):
        E = np.zeros_like(Y)
        E[:, k] = h
        np.testing.assert_allclose(Jy[:, :, k], (pc.constraint(x, Y + E) - pc.constraint(
            x, Y - E)) / (2 * h), atol=1e-7)


@pytest.mark.parametrize("case", ["planes only, rigid, target", "mixed, similarity, both"])
def test_monte_carlo_calibration(case):
    kind = "rigid" if "rigid" in case else "similarity"
    both = "both" in case
    n_pts = 0 if "only" in case else 2
    rng = np.random.default_rng(2100 + len(case))
    K = 200
    A = PLANES[:5]
    C3s = random_c3(rng, len(A), 2e-3, 0.02)
    C3t = random_c3(rng, len(A), 3e-3, 0.03)
    S0 = SRC[:n_pts]
    T0 = map_points(kind, S0)
    At0 = map_planes(kind, A)
    Cs = plane_cov(A, C3s) if both else None
    Ct = plane_cov(At0, C3t)
    cp = iso(n_pts, 0.01) if n_pts else None

    def fit(S, T, As, At):
        return fit_transform3d(model_for(kind), S, T, cp if both else None, cp,
                               planes_source=As, planes_target=At,
                               planes_source_covariance=Cs, planes_target_covariance=Ct)

    C = fit(S0, T0, A, At0).covariance_theoretical
    dev, vf = [], []
    for _ in range(K):
        S = S0 + (rng.normal(0, 0.01, S0.shape) if both else 0)
        T = T0 + rng.normal(0, 0.01, T0.shape)
        As = noisy_planes(rng, A, C3s) if both else A
        r = fit(S, T, As, noisy_planes(rng, At0, C3t))
        dev.append(deviation(r, kind))
        vf.append(r.variance_factor.estimate)
    dev = np.array(dev)
    U = dev.shape[1]
    assert_calibrated(vf, 3 * (n_pts + len(A)) - U, dev, C)


def test_full_rank_plane_covariance_is_projected():
    """A 4×4 covariance with variance along the normal gives the estimate of its projection
    onto the tangent space of the unit normal plus d."""
    rng = np.random.default_rng(5)
    A = PLANES[:4]
    At = noisy_planes(rng, map_planes("rigid", A), np.tile(np.diag([1e-6, 1e-6, 1e-4]),
                                                             (4, 1, 1)))
    full = np.tile(np.diag([1e-6, 1e-6, 1e-6, 1e-4]), (4, 1, 1))
    proj = plane_cov(At, np.tile(np.diag([1e-6, 1e-6, 1e-4]), (4, 1, 1)))
    r1 = fit_transform3d(model_for("rigid"), [], [], planes_source=A, planes_target=At,
                         planes_target_covariance=full)
    r2 = fit_transform3d(model_for("rigid"), [], [], planes_source=A, planes_target=At,
                         planes_target_covariance=proj)
    np.testing.assert_allclose(r1.values, r2.values, atol=1e-12)
    np.testing.assert_allclose(r1.covariance_theoretical, r2.covariance_theoretical, rtol=1e-9)


def test_degenerate_configurations_are_named():
    C = np.tile(np.diag([1e-6, 1e-6, 1e-6, 1e-4]), (6, 1, 1))

    def run(kind, A, S=SRC[:0]):
        return fit_transform3d(model_for(kind), S, map_points(kind, S),
                               None, iso(len(S), 0.01) if len(S) else None,
                               planes_source=A, planes_target=map_planes(kind, A),
                               planes_target_covariance=C[:len(A)])

    parallel = np.array([[0, 0, 1, 0.0], [0, 0, 1, 2.0], [0, 0, 1, 5.0]])
    with pytest.raises(DegenerateConfiguration, match="rotation is undetermined"):
        run("rigid", parallel)
    with pytest.raises(DegenerateConfiguration, match="rotation is undetermined"):
        run("rigid", parallel, SRC[:1])                      # one point + parallel planes
    # two planes: normals span a plane only → translation along their intersection line
    with pytest.raises(DegenerateConfiguration, match="translation is undetermined"):
        run("rigid", PLANES[:2])
    # normals of four planes all ⟂ z (coplanar normals)
    vertical = np.array([[1, 0, 0, 1.0], [0, 1, 0, 2.0], [0.6, 0.8, 0, 3.0],
                         [0.8, -0.6, 0, -1.0]])
    with pytest.raises(DegenerateConfiguration, match="translation is undetermined"):
        run("similarity", vertical)
    r = run("rigid", vertical, SRC[:1])                       # a point fixes it
    np.testing.assert_allclose(rotation_of(r), R_TRUE, atol=1e-10)
    # three planes always meet in one point: no scale
    with pytest.raises(DegenerateConfiguration, match="scale is undetermined"):
        run("similarity", PLANES[:3])
    p = np.array([1.0, 2.0, 3.0])
    through = np.c_[NORMALS, NORMALS @ p]
    with pytest.raises(DegenerateConfiguration, match="scale is undetermined"):
        run("similarity", through)
    with pytest.raises(DegenerateConfiguration, match="scale is undetermined"):
        run("similarity", through, p[None, :])               # the point on all planes
    r = run("similarity", through, p[None, :] + 1.0)          # a point off them: fine
    assert abs(r.values[6] - LAM) < 1e-10
    r = run("rigid", PLANES[:3])                              # 3 planes fix a motion
    np.testing.assert_allclose(r.values[3:6], T_TRUE, atol=1e-9)
    # mirrored normals
    At = map_planes("rigid", PLANES)
    At[:, 2] *= -1
    with pytest.raises(DegenerateConfiguration, match="reflection"):
        fit_transform3d(model_for("rigid"), [], [], planes_source=PLANES, planes_target=At,
                        planes_target_covariance=C)
    with pytest.raises(InvalidInput, match="Hessian form"):
        fit_transform3d(model_for("rigid"), [], [], planes_source=PLANES * 2,
                        planes_target=PLANES, planes_target_covariance=C)


def test_api_planes():
    client = TestClient(app)
    doc = client.post("/v1/fit/transform3d", json={**EXAMPLE_PLANES,
                                                   "transfer": [[5, 5, 5]]}).json()
    # the example: rotation about z by atan2(0.6, 0.8), τ = (512.3, 1043.8, 97.2), σ = 3 mm
    np.testing.assert_allclose(doc["parameters"]["values"][2], np.arctan2(0.6, 0.8), atol=1e-3)
    np.testing.assert_allclose(doc["parameters"]["values"][3:6], [512.3, 1043.8, 97.2],
                               atol=0.01)
    assert doc["variance_factor"]["redundancy"] == 3 * (3 + 2) - 6
    assert len(doc["diagnostics"]) == 5
    assert doc["diagnostics"][3]["indices"] == [9, 10, 11]
    assert len(doc["fitted"]) == 6 * 3 + 8 * 2
    assert "transfer" in doc["geometry"]
    assert "Hessian form" in doc["geometry"]["observation_blocks"][1]["representation"]
    # planes only (three planes fix a motion), source fixed
    A, At = PLANES[:3], map_planes("rigid", PLANES[:3])
    cov = np.diag([1e-6, 1e-6, 1e-6, 1e-4]).tolist()
    body = {"kind": "rigid", "planes": [{"source": a.tolist(), "target": b.tolist(),
                                         "target_covariance": cov} for a, b in zip(A, At,
                                                                                   strict=True)]}
    ok = client.post("/v1/fit/transform3d", json=body)
    assert ok.status_code == 200
    np.testing.assert_allclose(ok.json()["parameters"]["values"][:3], RV, atol=1e-9)
    bad = client.post("/v1/fit/transform3d", json={**body, "kind": "similarity"})
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert "scale" in bad.json()["detail"]
    bad = client.post("/v1/fit/transform3d", json={"kind": "rigid"})
    assert bad.status_code == 422 and bad.json()["code"] == "validation_error"
    ok = client.post("/v1/fit/transform3d", json={**body, "kind": "affine"})
    assert ok.status_code == 422 and ok.json()["code"] == "degenerate_configuration"
    assert "too few correspondences" in ok.json()["detail"]   # 3 planes: 9 equations for 12
    body["planes"][0]["source"] = [0, 0, 2, 1]
    bad = client.post("/v1/fit/transform3d", json=body)
    assert bad.status_code == 422 and "Hessian" in bad.json()["detail"]


def test_blocks_of_mixed_group_dimension_match_gauss_markov():
    """A 3-D point observed directly (block 1: 3 values, 3 constraints x − y = 0, correlated
    3×3 covariances) and through single heights (block 2: 1 value, 1 constraint x_z − y = 0):
    the Gauss–Helmert estimate over blocks of constraint groups of mixed dimension (3 and 1)
    equals the linear Gauss–Markov adjustment with the same mixed groups."""
    from engine.covariance import ObservationCovariance
    from engine.gauss_markov import adjust_linear

    rng = np.random.default_rng(11)
    P = np.array([1.0, 2.0, 3.0]) + rng.normal(0, 0.1, (4, 3))
    z = 3.0 + rng.normal(0, 0.05, 3)
    M = rng.normal(size=(4, 3, 3)) * 0.05
    Cp = M @ np.swapaxes(M, 1, 2) + 1e-3 * np.eye(3)
    cov_p = ObservationCovariance("blocks", 12, blocks={3: Cp}, groups=Groups.uniform(4, 3))
    cov_z = ObservationCovariance("diagonal", 3, sigmas=np.full(3, 0.05))
    b1 = ObservationBlock(lambda x, Y: x - Y, lambda x, Y: np.broadcast_to(np.eye(3), (4, 3, 3)),
                          lambda x, Y: -np.broadcast_to(np.eye(3), (4, 3, 3)), P, cov_p,
                          ("points",))
    b2 = ObservationBlock(lambda x, Y: x[2] - Y, lambda x, Y: np.tile([[[0.0, 0, 1]]], (3, 1, 1)),
                          lambda x, Y: -np.ones((3, 1, 1)), z[:, None], cov_z, ("heights",))
    gh = fit_gauss_helmert_blocks([b1, b2], np.zeros(3))
    members = [[3 * i, 3 * i + 1, 3 * i + 2] for i in range(4)] + [[12], [13], [14]]
    groups = Groups(15, members)
    A = np.vstack([np.tile(np.eye(3), (4, 1)), np.tile([[0.0, 0, 1]], (3, 1))])
    blocks = {3: Cp, 1: np.full((3, 1, 1), 0.05 ** 2)}
    gm = adjust_linear(A, np.r_[P.ravel(), z], groups=groups,
                       covariance=ObservationCovariance("blocks", 15, blocks=blocks,
                                                        groups=groups))
    np.testing.assert_allclose(gh.values, gm.values, atol=1e-12)
    np.testing.assert_allclose(gh.covariance_theoretical, gm.covariance_theoretical, rtol=1e-9)
    assert gh.diagnostics.groups.dimension.tolist() == [3, 3, 3, 3, 1, 1, 1]
    for name in ("test_statistic", "redundancy", "mdb", "sensitivity"):
        np.testing.assert_allclose(getattr(gh.diagnostics, name), getattr(gm.diagnostics, name),
                                   rtol=1e-8)
    np.testing.assert_allclose(gh.variance_factor.omega, gm.variance_factor.omega, rtol=1e-10)
    np.testing.assert_allclose(gh.fitted, np.r_[np.tile(gm.values, 4), np.full(3, gm.values[2])],
                               atol=1e-12)


def test_seed_19_5_direct_solution_and_its_errata():
    """Seed (19.156)–(19.159), N = R N' (N target, N' source normals as rows): the printed
    R = U Vᵀ of H = N'ᵀN = U Λ Vᵀ (19.157)/(19.158) is Rᵀ; corrected R = V Uᵀ. (19.159) with
    a point X'₀ on the source plane and X₀ on the target plane: Nᵢᵀ(R X'₀ − X₀) = −Nᵢᵀ T
    with the target normal Nᵢ, not the printed −Nⱼᵀ T (source normal)."""
    Ns, Nt = NORMALS, NORMALS @ R_TRUE.T
    U, _, Vt = np.linalg.svd(Ns.T @ Nt)
    assert np.linalg.norm(U @ Vt - R_TRUE) > 0.5                  # printed
    np.testing.assert_allclose(Vt.T @ U.T, R_TRUE, atol=1e-12)    # corrected
    X0s = PLANES[:, 3:] * Ns                                      # foot points n·x = d
    At = map_planes("rigid", PLANES)
    X0t = At[:, 3:] * Nt
    lhs = np.einsum("ij,ij->i", Nt, X0s @ R_TRUE.T - X0t)
    np.testing.assert_allclose(lhs, -Nt @ T_TRUE, atol=1e-12)     # corrected
    assert np.max(np.abs(lhs + Ns @ T_TRUE)) > 1.0                # printed


# -- affine transformations from plane pairs -------------------------------------------------
A_AFF = np.array([[1.2, 0.3, -0.2], [0.1, 0.9, 0.4], [-0.3, 0.2, 1.5]])


def affine_points(P):
    return P @ A_AFF.T + T_TRUE


def affine_planes(A):
    """x' = A x + τ: n·x = d ⇔ (A⁻ᵀn)·x' = d + (A⁻ᵀn)·τ, normalised (closed form)."""
    m = A[:, :3] @ np.linalg.inv(A_AFF)                      # rows (A⁻ᵀ n)ᵀ
    r = np.linalg.norm(m, axis=1)
    return np.c_[m / r[:, None], (A[:, 3] + m @ T_TRUE) / r]


X_AFF = np.r_[A_AFF.ravel(), T_TRUE]


def fit_affine(S, A, At, *, Cs=None, Ct=None, Sp=None, Tp=None, T=None):
    n = len(S)
    Ct = plane_cov(At, np.tile(np.diag([1e-6, 1e-6, 1e-4]), (len(A), 1, 1))) if Ct is None \
        else Ct
    return fit_transform3d(model_for("affine"), S, affine_points(S) if T is None else T,
                           Sp, (iso(n, 0.01) if n else None) if Tp is None else Tp,
                           planes_source=A, planes_target=At, planes_source_covariance=Cs,
                           planes_target_covariance=Ct)


def test_affine_plane_map_closed_form():
    """The closed form above against points: three points on the source plane map onto the
    mapped plane, and the mapped normal is ⟂ their mapped differences."""
    rng = np.random.default_rng(1)
    for a, b in zip(PLANES, affine_planes(PLANES), strict=True):
        X = rng.normal(size=(3, 3)) * 5
        X += (a[3] - X @ a[:3])[:, None] * a[:3]              # onto n·x = d
        np.testing.assert_allclose(affine_points(X) @ b[:3], b[3], atol=1e-12)


@pytest.mark.parametrize("n_points, n_planes", [(0, 4), (0, 6), (3, 3), (4, 2), (5, 6)])
@pytest.mark.parametrize("source_observed", [False, True])
def test_affine_exact_recovery(n_points, n_planes, source_observed):
    """4 planes in general position, 3 non-collinear points + 3 planes, 4 non-coplanar points +
    any planes determine the 12 parameters; error-free data give them exactly."""
    A = PLANES[:n_planes]
    S = SRC[:n_points]
    C = plane_cov(A, np.tile(np.diag([1e-6, 1e-6, 1e-4]), (len(A), 1, 1)))
    At = affine_planes(A)
    r = fit_affine(S, A, At, Cs=C if source_observed else None,
                   Sp=iso(n_points, 0.01) if source_observed and n_points else None)
    np.testing.assert_allclose(r.values, X_AFF, atol=1e-9)
    np.testing.assert_allclose(r.geometry.start, X_AFF, atol=1e-9)   # the direct solution
    assert r.variance_factor.redundancy == 3 * (n_points + n_planes) - 12
    assert "A⁻ᵀ" in r.geometry.observation_blocks[1]["representation"]
    np.testing.assert_allclose(r.fitted[6 * n_points:].reshape(-1, 8)[:, 4:], At, atol=1e-9)


def test_affine_plane_jacobians_by_finite_differences():
    rng = np.random.default_rng(17)
    model = model_for("affine")
    model.m_s, model.m_t = np.array([1.0, -2.0, 0.5]), np.array([3.0, 0.2, -1.0])
    x = np.r_[(A_AFF + rng.normal(0, 0.1, (3, 3))).ravel(), [0.7, -0.4, 1.1]]
    L = np.c_[PLANES, affine_planes(PLANES)]
    pc = AffinePlaneConstraints(model, L)
    Y = L + rng.normal(0, 0.05, L.shape)          # off the unit sphere as well
    h = 1e-6
    Jx = pc.jacobian_x(x, Y)
    for k in range(12):
        e = np.zeros(12)
        e[k] = h
        np.testing.assert_allclose(Jx[:, :, k], (pc.constraint(x + e, Y) - pc.constraint(
            x - e, Y)) / (2 * h), atol=1e-7)
    Jy = pc.jacobian_y(x, Y)
    for k in range(8):
        E = np.zeros_like(Y)
        E[:, k] = h
        np.testing.assert_allclose(Jy[:, :, k], (pc.constraint(x, Y + E) - pc.constraint(
            x, Y - E)) / (2 * h), atol=1e-7)
    # the constraints vanish on error-free data (uncentred planes, centred parameters)
    model.m_s, model.m_t = np.zeros(3), np.zeros(3)
    np.testing.assert_allclose(pc.constraint(X_AFF, L), 0, atol=1e-12)


def test_affine_planes_agree_with_independent_ml():
    """scipy least_squares on (A, τ) with the exact residuals of the minimal representation:
    a = Qᵀm̂/(n_obs·m̂) (the fitted normal n_obs + Q a ∥ m = A⁻ᵀn_s) and the distance residual
    (d_s + m·τ)/|m| − d_t, whitened by the 3×3 covariances; points (A s + τ − t)/σ."""
    rng = np.random.default_rng(31)
    S, A = SRC[:3], PLANES
    C3 = random_c3(rng, len(A), 2e-3, 0.02)
    Tn = affine_points(S) + rng.normal(0, 0.01, S.shape)
    At = noisy_planes(rng, affine_planes(A), C3)
    r = fit_affine(S, A, At, Ct=plane_cov(At, C3), T=Tn)
    Wc = [np.linalg.cholesky(np.linalg.inv(c)).T for c in C3]

    def res(p):
        M, t = p[:9].reshape(3, 3), p[9:]
        out = [(S @ M.T + t - Tn).ravel() / 0.01]
        Minv_T = np.linalg.inv(M).T
        for a, at, w in zip(A, At, Wc, strict=True):
            m = Minv_T @ a[:3]
            u = m / np.linalg.norm(m)
            Q = tangent_basis(at[:3])
            out.append(w @ np.r_[Q.T @ u / (at[:3] @ u),
                                 (a[3] + m @ t) / np.linalg.norm(m) - at[3]])
        return np.concatenate(out)

    ls = least_squares(res, X_AFF, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(r.values, ls.x, atol=1e-8)
    assert abs(r.variance_factor.omega - 2 * ls.cost) < 1e-8 * max(1.0, 2 * ls.cost)
    Cls = np.linalg.inv(ls.jac.T @ ls.jac)                     # same parameters: all of it
    np.testing.assert_allclose(r.covariance_theoretical, Cls, rtol=1e-5, atol=1e-14)


@pytest.mark.parametrize("case", ["planes only, target", "mixed, both"])
def test_affine_monte_carlo_calibration(case):
    both = "both" in case
    n_pts = 0 if "only" in case else 2
    rng = np.random.default_rng(3100 + len(case))
    K = 150
    A = PLANES if n_pts == 0 else PLANES[:5]
    C3s = random_c3(rng, len(A), 2e-3, 0.02)
    C3t = random_c3(rng, len(A), 3e-3, 0.03)
    S0 = SRC[:n_pts]
    T0 = affine_points(S0)
    At0 = affine_planes(A)
    Cs = plane_cov(A, C3s) if both else None
    Ct = plane_cov(At0, C3t)
    cp = iso(n_pts, 0.01) if n_pts else None

    def fit(S, T, As, At):
        return fit_transform3d(model_for("affine"), S, T, cp if both else None, cp,
                               planes_source=As, planes_target=At,
                               planes_source_covariance=Cs, planes_target_covariance=Ct)

    C = fit(S0, T0, A, At0).covariance_theoretical
    dev, vf = [], []
    for _ in range(K):
        S = S0 + (rng.normal(0, 0.01, S0.shape) if both else 0)
        T = T0 + rng.normal(0, 0.01, T0.shape)
        As = noisy_planes(rng, A, C3s) if both else A
        r = fit(S, T, As, noisy_planes(rng, At0, C3t))
        dev.append(r.values - X_AFF)
        vf.append(r.variance_factor.estimate)
    dev = np.array(dev)
    U = 12
    assert_calibrated(vf, 3 * (n_pts + len(A)) - U, dev, C)


def test_affine_degenerate_configurations_are_named():
    def run(A, S=SRC[:0]):
        return fit_affine(S, A, affine_planes(A))

    with pytest.raises(DegenerateConfiguration, match="too few correspondences"):
        run(PLANES[:3])                                        # 9 equations for 12
    p = np.array([1.0, 2.0, 3.0])
    through = np.c_[NORMALS, NORMALS @ p]                      # a scaling about p
    with pytest.raises(DegenerateConfiguration, match="one common point"):
        run(through)
    vertical = np.array([[1, 0, 0, 1.0], [0, 1, 0, 2.0], [0.6, 0.8, 0, 3.0],
                         [0.8, -0.6, 0, -1.0], [-0.28, 0.96, 0, 4.0]])
    with pytest.raises(DegenerateConfiguration, match="translation"):
        run(vertical)                                          # normals ⟂ z: a shift along z
    # three points (always coplanar) and one plane: it fixes only one equation across
    with pytest.raises(DegenerateConfiguration, match=r"matrix A.*coplanar"):
        run(PLANES[:1], SRC[:3])
    flat = SRC[:4].copy()
    flat[:, 2] = 20.0                                          # four coplanar points
    with pytest.raises(DegenerateConfiguration, match="coplanar"):
        run(PLANES[:2], flat)
    r = run(PLANES[:3], flat)                                  # three planes fix it
    np.testing.assert_allclose(r.values, X_AFF, atol=1e-9)
    r = run(through, p[None, :] + 1.0)                         # a point off the planes
    np.testing.assert_allclose(r.values, X_AFF, atol=1e-9)
    At = affine_planes(PLANES)
    At[2] *= -1                                                # the same plane, reversed
    with pytest.raises(DegenerateConfiguration, match="plane pair 2 is inconsistently"):
        fit_affine(SRC[:0], PLANES, At)


def test_api_affine_planes():
    client = TestClient(app)
    A, At = PLANES[:5], affine_planes(PLANES[:5])
    cov = np.diag([1e-6, 1e-6, 1e-6, 1e-4]).tolist()
    body = {"kind": "affine", "planes": [{"source": a.tolist(), "target": b.tolist(),
                                          "target_covariance": cov} for a, b in zip(A, At,
                                                                                    strict=True)]}
    ok = client.post("/v1/fit/transform3d", json=body)
    assert ok.status_code == 200
    doc = ok.json()
    np.testing.assert_allclose(doc["parameters"]["values"], X_AFF, atol=1e-9)
    assert doc["variance_factor"]["redundancy"] == 3 * 5 - 12
    assert len(doc["diagnostics"]) == 5
    mixed = {**body, "source": SRC[:2].tolist(), "target": affine_points(SRC[:2]).tolist(),
             "target_covariance": {"sigma": 0.01}, "transfer": [[5, 5, 5]]}
    doc = client.post("/v1/fit/transform3d", json=mixed).json()
    np.testing.assert_allclose(doc["parameters"]["values"], X_AFF, atol=1e-9)
    np.testing.assert_allclose(doc["geometry"]["transfer"]["points"][0],
                               affine_points(np.array([[5.0, 5, 5]]))[0], atol=1e-9)
    bad = client.post("/v1/fit/transform3d", json={**body, "planes": body["planes"][:3]})
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert "affinity is undetermined" in bad.json()["detail"]


def test_api_affine_planes_example():
    """The OpenAPI example: exact data of A (rounded to 0.1 mm and 1e-6 in the normals)."""
    from app.routers.transform3d import EXAMPLE_AFFINE_PLANES
    ok = TestClient(app).post("/v1/fit/transform3d", json=EXAMPLE_AFFINE_PLANES)
    assert ok.status_code == 200
    doc = ok.json()
    A = [0.8002, -0.6001, 0.0005, 0.5998, 0.8003, -0.0004, 0.0003, 0.0002, 1.0001]
    np.testing.assert_allclose(doc["parameters"]["values"][:9], A, atol=2e-5)
    np.testing.assert_allclose(doc["parameters"]["values"][9:], [512.3, 1043.8, 97.2],
                               atol=2e-3)
    assert doc["variance_factor"]["redundancy"] == 3 * 7 - 12
