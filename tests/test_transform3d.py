"""Absolute orientation (Horn 6.6 corrected, seed ch. 18.6): exact recovery of every kind,
comparison with scipy's Rotation.align_vectors (rotation and sensitivity), an independent
linear solve for the affinity, Horn's 1972 closed form with its errata, the Jacobians of the
rotation representations, Monte Carlo calibration with the source fixed and observed,
composition with a rigid motion of the target, degeneracies and the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import linalg, stats
from scipy.spatial.transform import Rotation

from app.main import app
from app.routers.transform3d import EXAMPLE
from engine.covariance import build_covariance
from engine.errors import DegenerateConfiguration
from engine.groups import Groups
from engine.manifolds import skew
from engine.models.transform3d import left_jacobian, model_for
from engine.models.transforms_common import fit_transform

R_TRUE = Rotation.from_rotvec([0.4, -1.2, 0.7]).as_matrix()
T_TRUE = np.array([3.0, -4.0, 5.0])
LAM = 1.7
A_TRUE = np.array([[1.1, 0.2, -0.1], [-0.3, 0.9, 0.05], [0.1, 0.15, 1.3]])
SRC = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.5], [10.0, 8.0, 1.2], [0.0, 8.0, 0.3],
                [5.0, 4.0, 6.0], [2.0, 6.0, 3.1], [7.0, 1.0, 4.0], [3.0, 3.0, -2.0]]) + 20.0
KINDS = ("rigid", "similarity", "affine")


def iso(n, sigma, d=3):
    return build_covariance(n * d, Groups.uniform(n, d), sigma=sigma)


def mapped(kind, P):
    if kind == "rigid":
        return P @ R_TRUE.T + T_TRUE
    if kind == "similarity":
        return LAM * P @ R_TRUE.T + T_TRUE
    return P @ A_TRUE.T + T_TRUE


def rotation_of(r):
    return r.extras["ambient_parameters"][:9].reshape(3, 3)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("observed", [False, True])
def test_exact_recovery(kind, observed):
    n = len(SRC)
    r = fit_transform(model_for(kind), SRC, mapped(kind, SRC), iso(n, 0.01) if observed
                      else None, iso(n, 0.01))
    if kind == "affine":
        np.testing.assert_allclose(r.values, np.r_[A_TRUE.ravel(), T_TRUE], atol=1e-10)
    else:
        np.testing.assert_allclose(rotation_of(r), R_TRUE, atol=1e-12)
        np.testing.assert_allclose(r.values[:3], Rotation.from_matrix(R_TRUE).as_rotvec(),
                                   atol=1e-12)
        np.testing.assert_allclose(r.values[3:6], T_TRUE, atol=1e-9)
        if kind == "similarity":
            assert r.values[6] == pytest.approx(LAM, abs=1e-12)
    assert r.variance_factor.omega < 1e-12
    assert r.variance_factor.redundancy == 3 * n - {"rigid": 6, "similarity": 7,
                                                    "affine": 12}[kind]


def test_rigid_agrees_with_scipy_align_vectors():
    rng = np.random.default_rng(0)
    n, sigma = len(SRC), 0.01
    T = mapped("rigid", SRC) + rng.normal(0, sigma, SRC.shape)
    r = fit_transform(model_for("rigid"), SRC, T, None, iso(n, sigma))
    Sc = SRC - SRC.mean(axis=0)
    rot, rssd, sens = Rotation.align_vectors(T - T.mean(axis=0), Sc, return_sensitivity=True)
    R = rotation_of(r)
    np.testing.assert_allclose(R, rot.as_matrix(), atol=1e-9)
    assert r.variance_factor.omega == pytest.approx(rssd ** 2 / sigma ** 2, rel=1e-8)
    # the sensitivity (Markley 1993) times σ² is the covariance of the small rotation of frame
    # A (left); scipy evaluates it at the observed target vectors, we at the fitted ones —
    # equal up to the noise level, and exactly equal given the fitted vectors
    C = r.covariance_theoretical[:3, :3]
    np.testing.assert_allclose(sens * sigma ** 2, C, rtol=2e-2)
    _, _, sens_fit = Rotation.align_vectors(Sc @ R.T, Sc, return_sensitivity=True)
    np.testing.assert_allclose(sens_fit * sigma ** 2, C, rtol=1e-9)


def test_affine_with_a_fixed_source_agrees_with_an_independent_linear_solve():
    rng = np.random.default_rng(8)
    n = len(SRC)
    G = rng.normal(size=(n, 3, 3)) * 0.01
    B = G @ np.swapaxes(G, 1, 2) + 1e-6 * np.eye(3)
    T = mapped("affine", SRC) + np.einsum("nij,nj->ni", np.linalg.cholesky(B),
                                          rng.normal(size=(n, 3)))
    r = fit_transform(model_for("affine"), SRC, T, None,
                      build_covariance(3 * n, Groups.uniform(n, 3), blocks=list(B)))
    A = np.zeros((n, 3, 12))
    for j in range(3):
        A[:, j, 3 * j:3 * j + 3] = SRC
        A[:, j, 9 + j] = 1.0
    W = np.linalg.inv(B)
    N = np.einsum("nau,nab,nbv->uv", A, W, A)
    x = np.linalg.solve(N, np.einsum("nau,nab,nb->u", A, W, T))
    np.testing.assert_allclose(r.values, x, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(r.covariance_theoretical, np.linalg.inv(N), rtol=1e-7,
                               atol=1e-14)
    v = np.einsum("nau,u->na", A, x) - T
    assert r.variance_factor.omega == pytest.approx(np.einsum("na,nab,nb->", v, W, v),
                                                    rel=1e-8)


def test_horn_1972_closed_form_with_its_errata():
    """Horn 6.6 (l.1555–1611): lengths of difference vectors give α², β², γ² (with lower-case
    x_ij on the right, l.1573 prints X_ij), then Rᵀ = (x' y' z')⁻¹ (X Y Z). On exact
    similarity data it reproduces our estimate. The printed orthogonalisation
    R − ½(RᵀR − I) (l.1597) misses the polar factor; R − ½R(RᵀR − I) finds it."""
    X = mapped("similarity", SRC)
    d_src = SRC[[1, 2, 3]] - SRC[[0, 1, 2]]
    d_tgt = X[[1, 2, 3]] - X[[0, 1, 2]]
    scales2 = np.linalg.solve(d_src ** 2, np.sum(d_tgt ** 2, axis=1))
    scaled = d_src * np.sqrt(scales2)
    R_horn = np.linalg.solve(scaled, d_tgt).T
    r = fit_transform(model_for("similarity"), SRC, X, None, iso(len(SRC), 0.01))
    np.testing.assert_allclose(R_horn, rotation_of(r), atol=1e-10)
    np.testing.assert_allclose(np.sqrt(scales2), r.values[6], rtol=1e-10)
    # orthogonalisation of 1.01·Rz(1.2) (the notes' check): the printed iteration converges
    # to an orthogonal matrix 0.038 (Frobenius) away from the polar factor Rz(1.2)
    Rz = Rotation.from_euler("z", 1.2).as_matrix()
    M = 1.01 * Rz
    polar = linalg.polar(M)[0]
    np.testing.assert_allclose(polar, Rz, atol=1e-14)
    good, bad = M.copy(), M.copy()
    for _ in range(60):
        good = good - 0.5 * good @ (good.T @ good - np.eye(3))
        bad = bad - 0.5 * (bad.T @ bad - np.eye(3))
    np.testing.assert_allclose(good, polar, atol=1e-12)
    np.testing.assert_allclose(bad.T @ bad, np.eye(3), atol=1e-9)
    assert np.linalg.norm(bad - polar) == pytest.approx(0.0377, abs=5e-4)
    newton = M.copy()
    for _ in range(20):
        newton = 0.5 * (np.linalg.inv(newton.T) + newton)               # l.1601: correct
    np.testing.assert_allclose(newton, polar, atol=1e-12)


def test_rotation_representations_and_their_jacobians():
    rng = np.random.default_rng(2)
    h = 1e-6
    for r in (rng.normal(size=3), np.array([1e-8, 0, 0]), np.array([0.0, 2.5, 1.0])):
        J = left_jacobian(r)
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            # exp(S(r + dr)) ≈ exp(S(J_l dr)) exp(S(r))
            D = Rotation.from_rotvec(r + e).as_matrix() @ Rotation.from_rotvec(r - e).as_matrix().T
            np.testing.assert_allclose(Rotation.from_matrix(D).as_rotvec() / 2, J[:, k] * h,
                                       atol=1e-12)
    # seed (18.58) as printed ((1 − sin θ)/θ³) is not the left Jacobian
    r = np.array([0.3, -0.9, 0.5])
    th, S = np.linalg.norm(r), skew(r)
    printed = np.eye(3) + (1 - np.cos(th)) / th ** 2 * S + (1 - np.sin(th)) / th ** 3 * S @ S
    assert np.abs(printed - left_jacobian(r)).max() > 1e-2
    # the geometry blocks' Jacobians along the left small rotation (and τ, λ)
    m = model_for("similarity")
    res = fit_transform(m, SRC, mapped("similarity", SRC), None, iso(len(SRC), 0.01))
    x = res.extras["ambient_parameters"]
    sp = m.inner_space()
    Rj = m.report_jacobian(x)
    for b in m.geometry(x, res):
        if b.name == "similarity":          # the small rotation is 0 at every estimate
            continue
        for k in range(7):
            e = np.zeros(7)
            e[k] = h
            vp = {c.name: c.values for c in m.geometry(sp.plus(x, e), res)}[b.name]
            vm = {c.name: c.values for c in m.geometry(sp.plus(x, -e), res)}[b.name]
            np.testing.assert_allclose(b.jacobian @ Rj[:, k], (vp - vm) / (2 * h), atol=1e-6,
                                       err_msg=b.name)
    # the report Jacobian itself (centred → given coordinates)
    for k in range(7):
        e = np.zeros(7)
        e[k] = h
        np.testing.assert_allclose(
            Rj[3:, k], (m.report(sp.plus(x, e)) - m.report(sp.plus(x, -e)))[3:] / (2 * h),
            atol=1e-6)
    q = {c.name: c.values for c in m.geometry(x, res)}["quaternion"]
    np.testing.assert_allclose(Rotation.from_quat(q, scalar_first=True).as_matrix(),
                               R_TRUE, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_jacobians_by_finite_differences(kind):
    rng = np.random.default_rng(7)
    m = model_for(kind)
    S = SRC + rng.normal(0, 0.3, SRC.shape)
    x = m.inner_space().normalise(m.initial(S, mapped(kind, SRC), np.ones(len(S)), 0.001))
    h = 1e-6
    Jx, Jp = m.jacobian_x(x, S), m.jacobian_p(x, S)
    for k in range(x.size):
        e = np.zeros(x.size)
        e[k] = h
        np.testing.assert_allclose(Jx[:, :, k], (m.apply(x + e, S) - m.apply(x - e, S)) / (
            2 * h), rtol=1e-6, atol=1e-6)
    for k in range(3):
        E = np.zeros_like(S)
        E[:, k] = h
        np.testing.assert_allclose(Jp[:, :, k], (m.apply(x, S + E) - m.apply(x, S - E)) / (
            2 * h), rtol=1e-6, atol=1e-6)


def _deviation(r, kind):
    """Estimate − truth in the representation of the covariance: left small rotation δr from
    R̂ R̃ᵀ = exp(S(δr)) (seed (18.117)), τ̂ − τ̃, λ̂ − λ̃."""
    dr = Rotation.from_matrix(rotation_of(r) @ R_TRUE.T).as_rotvec()
    return np.r_[dr, r.values[3:6] - T_TRUE, ([r.values[6] - LAM] if kind == "similarity"
                                              else [])]


@pytest.mark.parametrize("observed", [False, True])
def test_monte_carlo_calibration_of_the_similarity(observed):
    rng = np.random.default_rng(186 + observed)
    K, n, s_src, s_tgt = 250, len(SRC), 0.02, 0.01
    T0 = mapped("similarity", SRC)
    cs = iso(n, s_src) if observed else None
    ct = iso(n, s_tgt)
    C = fit_transform(model_for("similarity"), SRC, T0, cs, ct).covariance_theoretical
    dev, vf = [], []
    for _ in range(K):
        S = SRC + (rng.normal(0, s_src, SRC.shape) if observed else 0)
        r = fit_transform(model_for("similarity"), S, T0 + rng.normal(0, s_tgt, T0.shape), cs,
                          ct)
        dev.append(_deviation(r, "similarity"))
        vf.append(r.variance_factor.estimate)
    dev = np.array(dev)
    R = 3 * n - 7
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], K * R) / (K * R)
    assert lo < np.mean(vf) < hi
    z = np.linalg.solve(np.linalg.cholesky(C), dev.T)
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 7 * K)
    assert lo < np.sum(z * z) < hi
    bias = dev.mean(axis=0)
    assert K * bias @ np.linalg.solve(C, bias) < stats.chi2.ppf(0.999, 7)


@settings(max_examples=10, deadline=None)
@given(kind=st.sampled_from(KINDS), observed=st.booleans(),
       rotvec=st.tuples(*[st.floats(-2, 2)] * 3),
       shift=st.tuples(*[st.floats(-100, 100)] * 3), seed=st.integers(0, 999))
def test_a_rigid_motion_of_the_target_composes_with_the_estimate(kind, observed, rotvec, shift,
                                                                  seed):
    rng = np.random.default_rng(seed)
    n = len(SRC)
    S = SRC + rng.normal(0, 0.01, SRC.shape)
    T = mapped(kind, SRC) + rng.normal(0, 0.01, SRC.shape)
    M = Rotation.from_rotvec(rotvec).as_matrix()
    cs = iso(n, 0.01) if observed else None
    probe = np.array([[21.0, 22.0, 23.0], [0.0, 0.0, 0.0]])
    a = fit_transform(model_for(kind), S, T, cs, iso(n, 0.01), transfer=probe)
    b = fit_transform(model_for(kind), S, T @ M.T + shift, cs, iso(n, 0.01), transfer=probe)
    ta, tb = a.geometry["transfer"], b.geometry["transfer"]
    np.testing.assert_allclose(tb.points, ta.points @ M.T + shift, atol=1e-7)
    np.testing.assert_allclose(tb.covariance,
                               M @ ta.covariance @ M.T, rtol=1e-5, atol=1e-12)
    if kind != "affine":      # the rotation composes: R_b = M R_a, the small rotation rotates
        np.testing.assert_allclose(rotation_of(b), M @ rotation_of(a), atol=1e-9)
        np.testing.assert_allclose(b.covariance_theoretical[:3, :3],
                                   M @ a.covariance_theoretical[:3, :3] @ M.T, rtol=1e-5,
                                   atol=1e-14)
    assert b.variance_factor.omega == pytest.approx(a.variance_factor.omega, rel=1e-5, abs=1e-9)
    np.testing.assert_allclose(b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-4, atol=1e-7)
    p = rng.permutation(n)
    c = fit_transform(model_for(kind), S[p], T[p], cs, iso(n, 0.01))
    np.testing.assert_allclose(c.diagnostics.redundancy, a.diagnostics.redundancy[p],
                               rtol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_far_off_coordinates(kind):
    """UTM-like coordinates (5·10⁶ m, σ = 5 mm: 10⁻⁹ relative) converge like local ones (the
    estimation runs in centred coordinates); the estimate moves with the offsets."""
    rng = np.random.default_rng(4)
    n = len(SRC)
    S = SRC + rng.normal(0, 0.005, SRC.shape)
    T = mapped(kind, SRC) + rng.normal(0, 0.005, SRC.shape)
    o_s, o_t = np.array([4.5e5, 5.2e6, 300.0]), np.array([-3.1e5, 4.9e6, 120.0])
    c = iso(n, 0.005)
    a = fit_transform(model_for(kind), S, T, c, c)
    b = fit_transform(model_for(kind), S + o_s, T + o_t, c, c)
    M = a.values[:9].reshape(3, 3) if kind == "affine" else \
        rotation_of(a) * (a.values[6] if kind == "similarity" else 1.0)
    tb = b.values[9:12] if kind == "affine" else b.values[3:6]
    ta = a.values[9:12] if kind == "affine" else a.values[3:6]
    sd = b.std[9:12] if kind == "affine" else b.std[3:6]        # hundreds of metres
    assert np.max(np.abs(tb - (ta + o_t - M @ o_s)) / sd) < 1e-6
    assert b.variance_factor.omega == pytest.approx(a.variance_factor.omega, rel=1e-6)
    np.testing.assert_allclose(b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-5)


def test_degenerate_configurations_are_named():
    T = mapped("rigid", SRC)
    for kind, need in (("rigid", 3), ("similarity", 3), ("affine", 4)):
        with pytest.raises(DegenerateConfiguration, match="too few point pairs"):
            fit_transform(model_for(kind), SRC[:need - 1], T[:need - 1])
    with pytest.raises(DegenerateConfiguration, match="coincide"):
        fit_transform(model_for("rigid"), np.ones((4, 3)), T[:4])
    line = np.outer(np.arange(5.0), [1.0, 2.0, -1.0]) + 3.0
    for kind in ("rigid", "similarity"):
        with pytest.raises(DegenerateConfiguration, match=r"collinear.*rotation about"):
            fit_transform(model_for(kind), line, mapped(kind, line))
    plane = SRC.copy()
    plane[:, 2] = 20.0
    with pytest.raises(DegenerateConfiguration, match="coplanar"):
        fit_transform(model_for("affine"), plane, mapped("affine", plane))
    r = fit_transform(model_for("rigid"), plane, mapped("rigid", plane))    # fine for a motion
    np.testing.assert_allclose(rotation_of(r), R_TRUE, atol=1e-10)
    mirror = mapped("similarity", SRC) * np.array([1.0, 1.0, -1.0])
    for kind in ("rigid", "similarity"):
        with pytest.raises(DegenerateConfiguration, match="reflection"):
            fit_transform(model_for(kind), SRC, mirror, None, iso(len(SRC), 0.01))
    r = fit_transform(model_for("affine"), SRC, mirror, None, iso(len(SRC), 0.01))
    assert np.linalg.det(r.values[:9].reshape(3, 3)) < 0 and r.variance_factor.omega < 1e-12


def test_api_transform3d():
    client = TestClient(app)
    doc = client.post("/v1/fit/transform3d", json={**EXAMPLE, "transfer": [[5, 5, 5]]}).json()
    S, T = np.array(EXAMPLE["source"]), np.array(EXAMPLE["target"])
    # Umeyama on the equally weighted example is the exact Gauss–Markov optimum
    rot, _ = Rotation.align_vectors(T - T.mean(axis=0), S - S.mean(axis=0))
    rv = np.array(doc["parameters"]["values"][:3])
    np.testing.assert_allclose(Rotation.from_rotvec(rv).as_matrix(), rot.as_matrix(), atol=1e-9)
    g = doc["geometry"]
    q = np.array(g["quaternion"]["quaternion"]["value"])
    np.testing.assert_allclose(Rotation.from_quat(q, scalar_first=True).as_rotvec(), rv,
                               atol=1e-12)
    np.testing.assert_allclose(g["rotation_vector"]["rotation_vector"]["value"], rv, atol=1e-12)
    M = np.array(g["matrix"]["matrix"]["value"]).reshape(3, 4)
    np.testing.assert_allclose(g["transfer"]["points"][0], M[:, :3] @ [5, 5, 5] + M[:, 3],
                               atol=1e-9)
    assert set(doc["representation"]) == {"parameters", "similarity", "quaternion",
                                          "rotation_vector", "matrix", "transfer"}
    assert "left-multiplied" in doc["representation"]["parameters"]["description"]
    assert doc["variance_factor"]["redundancy"] == 3 * len(S) - 7
    assert len(doc["diagnostics"]) == len(S)
    for kind in KINDS:
        body = {"kind": kind, "source": SRC.tolist(), "target": mapped(kind, SRC).tolist(),
                "source_covariance": {"sigma": 0.01}, "target_covariance": {"sigma": 0.01}}
        assert client.post("/v1/fit/transform3d", json=body).status_code == 200
    bad = client.post("/v1/fit/transform3d", json={**EXAMPLE, "model": "homography"})
    assert bad.status_code == 422 and bad.json()["code"] == "validation_error"
    mirror = (T * [1, 1, -1]).tolist()
    bad = client.post("/v1/fit/transform3d", json={**EXAMPLE, "target": mirror})
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert "reflection" in bad.json()["detail"]
    bad = client.post("/v1/fit/transform3d", json={**EXAMPLE, "model": "rigid",
                                                   "source": [[0, 0, 0], [1, 1, 1], [2, 2, 2]],
                                                   "target": [[0, 0, 0], [1, 1, 1], [2, 2, 2]]})
    assert bad.json()["code"] == "degenerate_configuration"
    assert "collinear" in bad.json()["detail"]
