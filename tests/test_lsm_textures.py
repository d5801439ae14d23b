"""Least squares matching on real textures (scikit-image's sample images camera, astronaut,
brick, grass, text, moon; ``tests.textures``): convergence within the documented range and
at 8 px shifts, answers that never contradict themselves, and the verdict (false `suspect`
on correct matches, detection of wrong ones). The truth is the affinity used to resample the
image (scipy's cubic B-spline, independent of the matching's cubic convolution)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.errors import EngineError
from engine.matching import patches as pt
from engine.matching.lsm import match
from tests.textures import IMAGES, crop, pairs, textured_centres, warp

PER_IMAGE = 8
CORRECT = 0.5          # px: a match within this of the truth is correct


def _consistent(r, shape2) -> None:
    """What a 200 may never say: a mirrored or singular affinity, a non-positive contrast, a
    point outside patch 2, a non-positive variance factor or redundancy, a non-finite std."""
    assert np.linalg.det(r.A) > 0 and r.contrast > 0
    assert pt.inside(shape2, r.t[None, :], "bicubic")[0]
    assert r.variance_factor > 0 and r.redundancy_effective > 0
    std = np.sqrt(np.diag(r.covariance_theoretical))
    assert np.all(np.isfinite(std)) and np.all(std > 0)


def _run(mode, size, search, shift, **kw):
    ok = total = 0
    for k, name in enumerate(IMAGES):
        for p in pairs(name, PER_IMAGE, seed=k, size=size, search=search, shift=shift):
            total += 1
            try:
                r = match(p.patch1, p.patch2, mode=mode, sigma_n=(2.0, 2.0), ambiguity=False,
                          **kw)
            except EngineError:
                continue
            _consistent(r, p.patch2.shape)
            ok += np.hypot(*(r.t - p.t)) < CORRECT
    return ok, total


@pytest.mark.parametrize("mode, size, search, shift", [
    ("asymmetric", 21, 31, 2.0),      # documented range: template in a larger search patch
    ("symmetric", 21, 21, 2.0),
    ("asymmetric", 21, 41, 8.0),      # shifts up to 8 px where the search patch allows it
    ("symmetric", 31, 31, 8.0),
])
def test_both_modes_converge_on_real_textures(mode, size, search, shift):
    """Affine + radiometric, rotation ±10°, scale 0.9–1.1, gain 0.8–1.2, offset ±20, noise
    σ = 2: at least 95 % of the 48 textured pairs end within 0.5 px of the truth (before the
    Gauss–Newton approach phase and coarse-to-fine, asymmetric 21×21 in 31×31 converged on
    15 of 48)."""
    ok, total = _run(mode, size, search, shift)
    assert total == 6 * PER_IMAGE
    assert ok >= 0.95 * total, (ok, total)


def test_without_coarse_to_fine_large_shifts_fail_more_often():
    """The coarse levels and the NCC start are what make 8 px work: without them, the same
    asymmetric pairs converge correctly far less often."""
    ok, total = _run("asymmetric", 21, 41, 8.0, coarse_to_fine=False, search_start=False)
    assert ok < 0.8 * total, (ok, total)


def test_verdict_on_correct_and_on_wrong_matches():
    """Pure shifts (shift-only model, so that the model is right), asymmetric 21×21 in a
    41×41 search patch. Started at the truth: correct matches, at most 5 % `suspect`.
    Started 4–9 px away without the coarse levels and the NCC start: the matches that end
    more than 1.5 px from the truth (secondary minima) must be `suspect` (variance factor
    rejected or ambiguity: a restart elsewhere fits better), unless refused (422)."""
    rng = np.random.default_rng(0)
    good = good_suspect = wrong = wrong_suspect = refused = 0
    for k, name in enumerate(IMAGES):
        for p in pairs(name, PER_IMAGE, seed=k, size=21, search=41, rotation_deg=0.0,
                       scale=(1.0, 1.0)):
            for start in ("truth", "off"):
                a = rng.uniform(0, 2 * np.pi)
                t0 = p.t if start == "truth" else p.t + rng.uniform(4, 9) * np.array(
                    [np.cos(a), np.sin(a)])
                try:
                    r = match(p.patch1, p.patch2, mode="asymmetric", parameters="shift",
                              sigma_n=(2.0, 2.0), approximate_t=t0,
                              coarse_to_fine=start == "truth", search_start=start == "truth")
                except EngineError:
                    refused += start == "off"
                    continue
                _consistent(r, p.patch2.shape)
                d = np.hypot(*(r.t - p.t))
                suspect = r.summary.verdict == "suspect"
                if not r.ambiguity.acceptable:
                    assert suspect
                if d < CORRECT:
                    good += 1
                    good_suspect += suspect
                elif d > 1.5:
                    wrong += 1
                    wrong_suspect += suspect
    assert good >= 60 and good_suspect <= 0.05 * good, (good, good_suspect)
    assert wrong >= 3 and wrong_suspect == wrong, (wrong, wrong_suspect, refused)


def test_ambiguity_of_a_repeated_texture():
    """A periodic texture (period 8 px in x) in a 41×41 search patch: the position one period
    away fits as well, the match is ambiguous and `suspect`; an aperiodic texture is not."""
    yy, xx = np.mgrid[0:41, 0:41].astype(float)
    rng = np.random.default_rng(3)

    def periodic(x, y):
        return 128 + 40 * np.cos(2 * np.pi * x / 8) + 30 * np.cos(2 * np.pi * y / 13 + 1)

    g2 = periodic(xx - 20 - 0.3, yy - 20 + 0.2) + rng.normal(0, 1, (41, 41))
    y1, x1 = np.mgrid[0:21, 0:21].astype(float)
    g1 = periodic(x1 - 10, y1 - 10) + rng.normal(0, 1, (21, 21))
    r = match(g1, g2, mode="asymmetric", parameters="shift", sigma_n=(1.0, 1.0))
    assert not r.ambiguity.acceptable and r.summary.verdict == "suspect"
    assert r.ambiguity.value < r.ambiguity.threshold
    assert abs(abs(r.ambiguity.second["t"][0] - r.t[0]) - 8) < 0.5
    p = pairs("camera", 1, seed=0, size=21, search=41)[0]
    q = match(p.patch1, p.patch2, mode="asymmetric", sigma_n=(2.0, 2.0))
    assert q.ambiguity.acceptable and q.summary.verdict == "ok"


def test_unrelated_patches_are_never_accepted():
    """Patch 2 from another image: a 422 or a `suspect` verdict, never an `ok`."""
    a = pairs("brick", 6, seed=1, size=21, search=31)
    b = pairs("text", 6, seed=2, size=21, search=31)
    for p, q in zip(a, b, strict=True):
        try:
            r = match(p.patch1, q.patch2, mode="asymmetric", sigma_n=(2.0, 2.0))
        except EngineError:
            continue
        _consistent(r, q.patch2.shape)
        assert r.summary.verdict == "suspect"


@pytest.mark.parametrize("name", ["brick", "text", "moon"])
def test_symmetric_precision_is_honest_on_real_textures(name):
    """Monte Carlo (120 noise realisations, σ = 2 in both patches, symmetric affine +
    radiometric, 21×21): the empirical spread of every parameter over the reported one (√ of
    the mean reported variance) lies in [0.85, 1.15] — on patches with one weak direction
    (brick, moon: σ_tx ≈ 0.1–0.2 px against 0.03 px across) where, before the noise of both
    patches' gradients was removed from the bread B = J_sᵀ W J_n, it was 1.3–1.4."""
    rng = np.random.default_rng(5)
    centre = textured_centres(name, 3, 21, rng)[1]
    A, t = np.array([[1.03, 0.05], [-0.04, 0.98]]), np.array([0.4, -0.3])
    f1 = crop(name, centre, (21, 21))
    f2 = warp(name, centre, (21, 21), A, t, 1.1, 5.0)
    values, variances = [], []
    for _ in range(120):
        r = match(f1 + rng.normal(0, 2, f1.shape), f2 + rng.normal(0, 2, f2.shape),
                  mode="symmetric", sigma_n=(2.0, 2.0), approximate_A=A, approximate_t=t,
                  ambiguity=False, coarse_to_fine=False, search_start=False)
        values.append(r.values)
        variances.append(np.diag(r.covariance_theoretical))
    ratio = np.std(values, axis=0, ddof=1) / np.sqrt(np.mean(variances, axis=0))
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio


def test_noise_estimated_from_the_residuals_when_sigma_n_is_omitted():
    """σ_n omitted (noise 2 added): the estimate from the residuals of the match lies within
    15 % of 2 on band-limited textures, is reported reliable, and gives the standard
    deviations of the answer with σ_n = 2 given to within 15 %; its reported relative std
    1/√(2 R_eff) is the Monte Carlo spread of the estimate (30 noise realisations)."""
    for k, name in enumerate(("camera", "grass", "text")):
        for p in pairs(name, 2, seed=k, size=21, search=31):
            r = match(p.patch1, p.patch2, mode="asymmetric", ambiguity=False)
            given = match(p.patch1, p.patch2, mode="asymmetric", ambiguity=False,
                          sigma_n=(2.0, 2.0))
            for noise in r.noise:
                assert noise["estimated"] and noise["reliable"]
                assert abs(noise["sigma"] - 2.0) < 0.3, noise
            ratio = np.sqrt(np.diag(r.covariance_theoretical)
                            / np.diag(given.covariance_theoretical))
            assert np.all(np.abs(ratio - 1) < 0.15), ratio
            assert r.summary.verdict == "ok"
    rng = np.random.default_rng(4)
    c = textured_centres("brick", 1, 21, rng)[0]
    f1, f2 = crop("brick", c, (21, 21)), warp("brick", c, (21, 21), np.eye(2),
                                              np.array([0.3, 0.2]))
    est, rel = [], []
    for _ in range(30):
        r = match(f1 + rng.normal(0, 2, f1.shape), f2 + rng.normal(0, 2, f2.shape),
                  mode="symmetric", parameters="shift", ambiguity=False,
                  coarse_to_fine=False, search_start=False, approximate_t=[0.3, 0.2])
        est.append(r.noise[0]["sigma"])
        rel.append(r.noise[0]["relative_std"])
    assert abs(np.mean(est) - 2.0) < 0.1
    assert 0.6 < np.std(est, ddof=1) / np.mean(est) / np.mean(rel) < 1.5


def test_single_patch_noise_estimate_is_fooled_by_sharp_texture_the_residual_one_less():
    """Sharp (unblurred) grass, pure shift, noise 2: the single-patch (Immerkær) estimate is
    inflated by the texture (> 2× the noise); the estimate from the residuals is far closer,
    though above 2 — aliased texture does not interpolate exactly, and that model error is
    part of the match's real scatter."""
    import tests.textures as tx
    old = tx.PSF
    tx.PSF = 0.0
    tx.image.cache_clear()
    tx._spline.cache_clear()
    try:
        for p in pairs("grass", 4, seed=3, size=21, search=31, rotation_deg=0.0,
                       scale=(1.0, 1.0)):
            r = match(p.patch1, p.patch2, mode="asymmetric", parameters="shift",
                      ambiguity=False)
            single = r.noise[0]["single_patch_estimate"]["sigma"]
            assert single > 4.0
            assert r.noise[0]["sigma"] < 0.7 * single
    finally:
        tx.PSF = old
        tx.image.cache_clear()
        tx._spline.cache_clear()
