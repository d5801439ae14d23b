"""Least squares matching of many pairs at once (``engine.matching.lsm_batch``, the engine of
/v1/match/points) gives, pair by pair, the answer of the single match (``lsm.match``) — the
estimate, its covariance, variance factor, effective redundancy, verdict, ambiguity,
iteration history and the extremes of the self-diagnosis summary, or the same error — to
rounding (10⁻⁸ relative), on real textures with and without the coarse levels, for every
parameter set, with and without radiometry, bicubic and bilinear, with and without
interpolation-aware weights; the compiled sampler equals ``patches.sample``; and the NCC map
(by FFT) is the correlation coefficient computed directly."""

from __future__ import annotations

import numpy as np
import pytest

from engine.errors import EngineError
from engine.matching import lsm, lsm_batch
from engine.matching.ambiguity import ncc_map
from tests.textures import image, pairs, warp

RTOL = 1e-8


def _scene():
    """Real textured pairs (patch 2 under a random affinity, shifts up to 3 px: some need the
    coarse levels), one unrelated pair (an error or a suspect match) and one pair of another
    size (matched on its own)."""
    ps = pairs("camera", 5, seed=3, size=21, search=31, shift=3.0) + \
        pairs("brick", 4, seed=4, size=21, search=31, shift=1.0)
    P1 = [p.patch1 for p in ps]
    P2 = [p.patch2 for p in ps]
    rng = np.random.default_rng(5)
    P1.append(ps[0].patch1)
    P2.append(100 + 30 * rng.standard_normal((31, 31)))          # unrelated: pure noise
    q = pairs("grass", 1, seed=6, size=15, search=25)[0]
    P1.append(q.patch1)
    P2.append(q.patch2)
    n = len(P1)
    return P1, P2, [np.eye(2)] * n, [np.zeros(2)] * n


def _same(batch, single) -> None:
    if isinstance(single, EngineError):
        assert isinstance(batch, EngineError), batch
        assert (batch.code, batch.detail, batch.extra.get("failed_check")) == \
            (single.code, single.detail, single.extra.get("failed_check"))
        assert len(batch.extra.get("history") or []) == len(single.extra.get("history") or [])
        return
    assert not isinstance(batch, EngineError), batch.detail
    # the verdict before the summary is built (a deferred one: certified ``ok``), then after
    assert batch.verdict == single.summary.verdict
    np.testing.assert_allclose(batch.values, single.values, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(np.sqrt(np.diag(batch.covariance_theoretical)),
                               np.sqrt(np.diag(single.covariance_theoretical)), rtol=RTOL)
    np.testing.assert_allclose(batch.covariance_theoretical, single.covariance_theoretical,
                               rtol=RTOL, atol=RTOL * np.max(np.abs(
                                   single.covariance_theoretical)))
    for name in ("variance_factor", "redundancy_effective", "omega"):
        np.testing.assert_allclose(getattr(batch, name), getattr(single, name), rtol=RTOL)
    assert batch.summary.verdict == single.summary.verdict
    for name in ("max_residual", "min_redundancy_number", "max_test_statistic", "max_mdb",
                 "max_sensitivity", "max_influence", "conditioning"):
        b, s = getattr(batch.summary, name), getattr(single.summary, name)
        assert getattr(b, "at", None) == getattr(s, "at", None), name
        assert b.acceptable == s.acceptable, name
        np.testing.assert_allclose(b.value, s.value, rtol=RTOL, err_msg=name)
    np.testing.assert_allclose(batch.summary.max_test_statistic.p_value_familywise,
                               single.summary.max_test_statistic.p_value_familywise, rtol=RTOL)
    assert batch.summary.messages == single.summary.messages
    assert batch.start == single.start
    assert [h["step"] for h in batch.history] == [h["step"] for h in single.history]
    assert [h["level"] for h in batch.history] == [h["level"] for h in single.history]
    assert batch.residuals["at"] == single.residuals["at"]
    np.testing.assert_allclose(batch.sigma_n, single.sigma_n, rtol=RTOL)
    assert batch.noise_from_residuals == single.noise_from_residuals
    for nb, ns in zip(batch.noise, single.noise, strict=True):
        np.testing.assert_allclose(nb["sigma"], ns["sigma"], rtol=RTOL)
        assert (nb.get("reliable"), nb.get("why_unreliable") is None) == \
            (ns.get("reliable"), ns.get("why_unreliable") is None)
    for name in ("max_abs_normalised", "rms_whitened", "min_redundancy_number",
                 "mean_redundancy_number"):
        np.testing.assert_allclose(batch.residuals[name], single.residuals[name], rtol=RTOL,
                                   err_msg=name)
    if single.ambiguity is None:
        assert batch.ambiguity is None
    else:
        assert batch.ambiguity.acceptable == single.ambiguity.acceptable
        assert (batch.ambiguity.value is None) == (single.ambiguity.value is None)


@pytest.mark.parametrize("parameters, ambiguity, extra", [
    ("affine", True, {}), ("shift", False, {}), ("shift_scale", False, {}),
    ("affine", False, {"radiometric": False, "interpolation": "bilinear"}),
    ("affine", False, {"interpolation_aware": False, "coarse_to_fine": False})])
def test_each_pair_gets_the_single_match_answer(parameters, ambiguity, extra, monkeypatch):
    P1, P2, As, ts = _scene()
    opts = dict(mode="asymmetric", parameters=parameters, sigma_n=(2.0, 2.0),
                ambiguity=ambiguity, **extra)
    singles = []
    single = lsm_batch._single
    monkeypatch.setattr(lsm_batch, "_single", lambda *a: singles.append(a) or single(*a))
    many = lsm_batch.match_many(P1, P2, As, ts, **opts)
    # vectorised: only the pair of its own size and the rare paths are single matches
    assert any(a[0] is P1[-1] for a in singles) and len(singles) <= 3
    # sure-ok pairs answer their verdict with the summary not yet built (``_same`` checks it
    # against the single match's summary before and after building it); with the full
    # model most pairs are ok (shift or shift_scale under an affinity: the variance factor
    # test rejects)
    deferred = sum(isinstance(r, lsm_batch.DeferredSummary) and r._later is not None
                   for r in many)
    assert deferred >= 3 or parameters != "affine" or extra
    levels = 0
    for k in range(len(P1)):
        try:
            single = lsm.match(P1[k], P2[k], approximate_A=As[k], approximate_t=ts[k], **opts)
        except EngineError as exc:
            single = exc
        _same(many[k], single)
        if not isinstance(single, EngineError):
            levels += any(h["level"] > 0 for h in single.history)
    assert levels >= 1 or not opts.get("coarse_to_fine", True)   # the coarse levels ran
    assert isinstance(many[-2], EngineError)        # the unrelated pair: the same error


def test_a_bad_patch_in_the_stack_gets_the_single_match_error():
    """A NaN in one patch 1, a grey value beyond ±1e12 in one patch 2 (the stack's patches
    are checked at once; where that fails each on its own): those pairs get the single
    match's input error (code, detail, pixel path), the others their answer."""
    ps = pairs("camera", 4, seed=3, size=21, search=31, shift=1.0)
    P1, P2 = [p.patch1.copy() for p in ps], [p.patch2.copy() for p in ps]
    P1[1][3, 4] = np.nan
    P2[2][5, 6] = 2e12
    As, ts = [np.eye(2)] * 4, [np.zeros(2)] * 4
    opts = dict(mode="asymmetric", parameters="affine", sigma_n=(2.0, 2.0), ambiguity=False)
    many = lsm_batch.match_many(P1, P2, As, ts, **opts)
    for k in range(4):
        try:
            single = lsm.match(P1[k], P2[k], approximate_A=As[k], approximate_t=ts[k], **opts)
        except EngineError as exc:
            single = exc
        _same(many[k], single)
    assert [isinstance(r, EngineError) for r in many] == [False, True, True, False]
    assert many[1].path == ("patch1", 3, 4) and many[2].path == ("patch2", 5, 6)


@pytest.mark.parametrize("opts", [
    dict(mode="asymmetric", parameters="shift", sigma_n=(None, 2.0), ambiguity=False),
    dict(mode="symmetric", parameters="affine", sigma_n=(2.0, 2.0), ambiguity=True),
    dict(mode="symmetric", parameters="shift", sigma_n=(None, None), ambiguity=False)])
def test_modes_the_batch_does_not_vectorise_are_the_single_match(opts):
    """Symmetric mode and one noise omitted, the other given: pair by pair the single
    match's answer or error (the symmetric pairs: patch 2 of patch 1's size)."""
    ps = pairs("camera", 3, seed=3, size=21, search=31 if opts["mode"] == "asymmetric"
               else 21, shift=1.0)
    P1, P2 = [p.patch1 for p in ps], [p.patch2 for p in ps]
    As, ts = [np.eye(2)] * 3, [np.zeros(2)] * 3
    many = lsm_batch.match_many(P1, P2, As, ts, **opts)
    answered = 0
    for k in range(3):
        try:
            single = lsm.match(P1[k], P2[k], approximate_A=As[k], approximate_t=ts[k], **opts)
        except EngineError as exc:
            single = exc
        _same(many[k], single)
        answered += not isinstance(single, EngineError)
    assert answered >= 2


@pytest.mark.parametrize("parameters, ambiguity", [("affine", True), ("shift", False)])
def test_an_omitted_noise_is_estimated_in_the_batch(parameters, ambiguity, monkeypatch):
    """Both noises omitted (the single-patch estimates, then σ̂ from the residuals and the
    iteration again, twice): vectorised — only the pair of its own size and rare paths are
    single matches — and pair by pair the single match's answer (its noise estimate, its
    reliability, the messages and verdict) or error."""
    P1, P2, As, ts = _scene()
    opts = dict(mode="asymmetric", parameters=parameters, sigma_n=(None, None),
                ambiguity=ambiguity)
    singles = []
    single = lsm_batch._single
    monkeypatch.setattr(lsm_batch, "_single", lambda *a: singles.append(a) or single(*a))
    many = lsm_batch.match_many(P1, P2, As, ts, **opts)
    assert any(a[0] is P1[-1] for a in singles) and len(singles) <= 3
    estimated = 0
    for k in range(len(P1)):
        try:
            one = lsm.match(P1[k], P2[k], approximate_A=As[k], approximate_t=ts[k], **opts)
        except EngineError as exc:
            one = exc
        _same(many[k], one)
        estimated += not isinstance(one, EngineError) and one.noise_from_residuals
    assert estimated >= 6


def _keypoint_pairs():
    """The scene of bench/lsm_points_vs_ecc.py (camera, affinity 1.02·R(3°), t = (1.3, −0.7)
    px about the image centre, noise σ = 2 in both images) at three of its keypoints whose
    coarse level σ = 2 leaves the search window (the single match skips that level): patch
    1 21×21 around the keypoint, patch 2 31×31 around its integer prediction."""
    rng = np.random.default_rng(0)
    g = image("camera")
    h, w = g.shape
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    phi = np.radians(3.0)
    A = 1.02 * np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    g1 = g + rng.normal(0, 2.0, g.shape)
    g2 = warp("camera", tuple(c), g.shape, A, np.array([1.3, -0.7])) + rng.normal(0, 2.0,
                                                                                 g.shape)
    P1, P2 = [], []
    for x, y in ((211.60905028677803, 286.9573470051659), (52.2406856540244, 176.1683968352861),
                 (51.67164074483015, 176.36816330070803)):
        p = np.array([x, y])
        s = np.round(c + A @ (p - c) + [1.3, -0.7] - p).astype(int)
        xi, yi = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
        P1.append(g1[yi - 10:yi + 11, xi - 10:xi + 11])
        P2.append(g2[yi + s[1] - 15:yi + s[1] + 16, xi + s[0] - 15:xi + s[0] + 16])
    return P1, P2


def test_a_coarse_level_the_single_match_skips_is_skipped_in_the_batch(monkeypatch):
    """A coarse level whose single iteration surely raises (the overlap leaves the window) is
    skipped by the batch as by the single match — no single match is run — and the answers
    (or errors) are the single ones."""
    P1, P2 = _keypoint_pairs()
    As, ts = [np.eye(2)] * 3, [np.zeros(2)] * 3
    opts = dict(mode="asymmetric", parameters="affine", sigma_n=(2.0, 2.0), ambiguity=True)
    singles = []
    single = lsm_batch._single
    monkeypatch.setattr(lsm_batch, "_single", lambda *a: singles.append(a) or single(*a))
    many = lsm_batch.match_many(P1, P2, As, ts, **opts)
    assert not singles
    skipped = 0
    for k in range(3):
        try:
            one = lsm.match(P1[k], P2[k], approximate_A=As[k], approximate_t=ts[k], **opts)
        except EngineError as exc:
            one = exc
        _same(many[k], one)
        hist = one.history if not isinstance(one, EngineError) else \
            one.extra.get("history") or []
        levels = {h["level"] for h in hist}
        skipped += 4.0 in levels and 2.0 not in levels
    assert skipped >= 1


def test_ncc_map_is_the_correlation_coefficient():
    """ρ at every valid position from np.corrcoef of the window and the template; a constant
    window gives 0."""
    rng = np.random.default_rng(7)
    image = 100 + 20 * rng.standard_normal((2, 17, 15))
    image[1, :9, :8] = 50.0                         # a constant window at (0, 0)
    template = 100 + 20 * rng.standard_normal((2, 9, 8))
    rho = ncc_map(template, image)
    assert rho.shape == (2, 9, 8)
    for p in range(2):
        for i in range(9):
            for j in range(8):
                win = image[p, i:i + 9, j:j + 8]
                want = 0.0 if np.ptp(win) == 0 else np.corrcoef(win.ravel(),
                                                                template[p].ravel())[0, 1]
                assert abs(rho[p, i, j] - want) < 1e-12, (p, i, j)


@pytest.mark.parametrize("kind", ["bilinear", "bicubic"])
def test_compiled_sampler_is_the_interpolation_of_patches_sample(kind):
    """``lsm_kernels.sample_stack`` (value, gradient, q²) equals ``patches.sample`` at points
    inside, on pixel rows/columns and beyond the border (clipped support), image by image."""
    from engine.matching import patches
    from engine.matching.lsm_kernels import sample_stack
    rng = np.random.default_rng(8)
    images = rng.normal(100, 20, (3, 9, 11))
    pts = rng.uniform(-7, 7, (3, 60, 2))
    pts[:, :5] = np.round(pts[:, :5])                      # integer positions
    want = patches.sample(images, pts, kind)
    value, grad, q2 = sample_stack(images, pts, kind)
    np.testing.assert_allclose(value.ravel(), want.value, rtol=1e-13, atol=1e-10)
    np.testing.assert_allclose(grad.reshape(-1, 2), want.gradient, rtol=1e-13, atol=1e-10)
    np.testing.assert_allclose(q2.ravel(), want.q2, rtol=1e-13)
    value, _, _ = sample_stack(images, pts[[2, 0]], kind, np.array([2, 0]))
    np.testing.assert_allclose(value.ravel(), patches.sample(images[[2, 0]], pts[[2, 0]],
                                                             kind).value, rtol=1e-13,
                               atol=1e-10)


def test_definiteness_by_cholesky_decides_as_the_generalised_eigenvalue():
    """``lsm_kernels.definite_above(B, N, τ)`` (two Cholesky factorisations) says whether the
    smallest eigenvalue of sym(B) relative to N — scipy's generalised ``eigh``, as the single
    match computes it — exceeds τ: random 8×8 problems with λ_min spread around τ = 0.02
    (none within 1e-6 of it), a non-positive-definite N and a non-finite B are False."""
    from scipy import linalg

    from engine.matching.lsm_kernels import definite_above
    rng = np.random.default_rng(11)
    seen = set()
    for _ in range(300):
        X = rng.standard_normal((40, 8)) * rng.uniform(0.1, 30, 8)
        N = X.T @ X
        B = N * rng.uniform(-0.05, 0.1) + 0.01 * rng.standard_normal((8, 8)) * np.sqrt(
            np.outer(np.diag(N), np.diag(N)))
        lam = linalg.eigh(0.5 * (B + B.T), N, eigvals_only=True)[0]
        if abs(lam - 0.02) < 1e-6:
            continue
        seen.add(bool(lam > 0.02))
        assert definite_above(B, N, 0.02) == (lam > 0.02), lam
    assert seen == {True, False}
    N = np.diag([1.0, 2.0, -1e-3])
    assert not definite_above(np.eye(3), N, 0.0)
    assert not definite_above(np.full((3, 3), np.nan), np.eye(3), 0.0)


def test_warm_up_compiles_the_kernels_the_batch_calls():
    """``lsm_kernels.warm_up`` (run by ``app.warmup`` at install and start) compiles every
    kernel with the argument types of the real calls: a batch match afterwards adds no
    signature (no compilation on the first request)."""
    from engine.matching import lsm_kernels
    kernels = (lsm_kernels.sample_stack_kernel, lsm_kernels.iterate_stack,
               lsm_kernels.statistics_stack)
    lsm_kernels.warm_up()
    before = [len(k.signatures) for k in kernels]
    assert all(before)
    P1, P2, As, ts = _scene()
    for extra in ({}, {"parameters": "shift_scale", "radiometric": False,
                       "interpolation": "bilinear"}):
        lsm_batch.match_many(P1[:3], P2[:3], As[:3], ts[:3], **{
            "mode": "asymmetric", "parameters": "affine", "sigma_n": (2.0, 2.0),
            "ambiguity": False, **extra})
    assert [len(k.signatures) for k in kernels] == before


def _ramp_pair(delta: float, t: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """A patch that varies in y (a sum of sines) on a ramp 4x in x, plus δ·k(x, y): the x
    gradient is 4 + δ·∂k/∂x, so the shift-x column of J_n is the brightness column up to
    δ (relative singular value ≈ 8e-2·δ); patch 2 the same function shifted by integer t
    (its bicubic interpolation exact)."""
    def g(x, y):
        return (100 + 4.0 * x + 20 * np.sin(0.9 * y) + 12 * np.sin(2.1 * y + 1)
                + 7 * np.sin(0.37 * y + 2) + delta * (np.sin(1.3 * x + 0.7 * y)
                                                      + np.cos(0.5 * x - 1.1 * y)))
    y1, x1 = np.mgrid[-10:11, -10:11].astype(float)
    y2, x2 = np.mgrid[-15:16, -15:16].astype(float)
    return g(x1, y1), g(x2 - t[0], y2 - t[1])


def _design_ratio(p1: np.ndarray, p2: np.ndarray, t: tuple[float, float]) -> float:
    """s_min/s_max of the column-scaled whitened J_n at the truth, by an SVD of the design."""
    ev = lsm._Problem(p1, p2, mode="asymmetric", kind="shift", radiometric=True,
                      M0=np.eye(2), sigma=(1.0, 1.0), interpolation="bicubic",
                      interpolation_aware=True).evaluate(np.array([*t, 1.0, 0.0]), None)
    A = ev.Jn / np.sqrt(ev.var)[:, None]
    s = np.linalg.svd(A / np.linalg.norm(A, axis=0), compute_uv=False)
    return float(s[-1] / s[0])


def test_a_nearly_rank_deficient_pair_gets_the_single_match_rank_decision(monkeypatch):
    """Relative singular values of J_n from 1e-7 down to 1e-12, around the single match's
    RANK_RTOL = 1e-11 (which the eigenvalues of the normal matrix cannot resolve: there the
    batch once answered where the single match refuses): each pair goes to the single match
    and gets its answer or its rank_deficient error."""
    from engine.linalg import RANK_RTOL
    opts = dict(mode="asymmetric", parameters="shift", sigma_n=(1.0, 1.0), ambiguity=False,
                coarse_to_fine=False, search_start=False)
    cases = [(d, t) for d in (1e-6, 1e-9, 1e-10) for t in ((0.0, 0.0), (1.0, 0.0))]
    P = [_ramp_pair(d, t) for d, t in cases]
    ratios = [_design_ratio(p1, p2, t) for (p1, p2), (_, t) in zip(P, cases, strict=True)]
    assert max(ratios) < lsm_batch.RANK_ROUTE / 10          # all below the routing limit
    assert min(ratios) < RANK_RTOL < max(ratios)            # on both sides of the single test
    singles = []
    single = lsm_batch._single
    monkeypatch.setattr(lsm_batch, "_single", lambda *a: singles.append(a) or single(*a))
    many = lsm_batch.match_many([p[0] for p in P], [p[1] for p in P], [np.eye(2)] * len(P),
                                [np.zeros(2)] * len(P), **opts)
    assert len(singles) == len(P)                            # the slow route, every one
    refused = 0
    for (p1, p2), r, b in zip(P, ratios, many, strict=True):
        try:
            one = lsm.match(p1, p2, approximate_A=np.eye(2), approximate_t=np.zeros(2), **opts)
        except EngineError as exc:
            one = exc
        _same(b, one)
        if r < RANK_RTOL / 2:
            assert isinstance(b, EngineError) and b.code == "rank_deficient"
        refused += isinstance(one, EngineError)
    assert 0 < refused < len(P)


def test_ordinary_textured_pairs_never_take_the_rank_route(monkeypatch):
    """Real textures (affine, radiometry, coarse levels): the rank test of the batch passes
    for sure on every pair (no single match is run)."""
    ps = pairs("camera", 4, seed=11, size=21, search=31, shift=1.0) + \
        pairs("brick", 4, seed=12, size=21, search=31, shift=1.0)
    singles = []
    single = lsm_batch._single
    monkeypatch.setattr(lsm_batch, "_single", lambda *a: singles.append(a) or single(*a))
    many = lsm_batch.match_many([p.patch1 for p in ps], [p.patch2 for p in ps],
                                [np.eye(2)] * len(ps), [np.zeros(2)] * len(ps),
                                mode="asymmetric", parameters="affine", sigma_n=(2.0, 2.0),
                                ambiguity=False)
    assert not singles
    assert sum(not isinstance(r, EngineError) for r in many) >= 6
