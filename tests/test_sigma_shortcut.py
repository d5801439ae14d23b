"""``sigma=`` in the public fitters: the same answer as ``covariance=`` with Σ = σ²I (checked
against an independent weighted least squares), both at once an error at ``sigma``."""

import numpy as np
import pytest

from engine import EngineError, Groups, adjust_linear, build_covariance, fit_explicit
from engine.models import Circle2D, PolynomialBasis, fit_basis, fit_line2d, fit_point_model

XS = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
L = np.array([1.02, 1.49, 2.03, 2.48, 3.01, 3.52])
A = np.c_[np.ones(6), XS]


def test_linear_sigma_equals_the_covariance_and_scales_the_std():
    r = adjust_linear(A, L, sigma=0.02)
    x = np.linalg.lstsq(A, L, rcond=None)[0]
    std = 0.02 * np.sqrt(np.diag(np.linalg.inv(A.T @ A)))
    assert r.values == pytest.approx(x, rel=1e-12)
    assert r.std == pytest.approx(std, rel=1e-10)
    same = adjust_linear(A, L, covariance=build_covariance(6, Groups(6), sigma=0.02))
    assert r.variance_factor.estimate == pytest.approx(same.variance_factor.estimate, rel=1e-12)
    with pytest.raises(EngineError) as err:
        adjust_linear(A, L, sigma=0.02, covariance=build_covariance(6, Groups(6), sigma=0.02))
    assert err.value.path == ("sigma",)
    with pytest.raises(EngineError) as err:
        adjust_linear(A, L, sigma=-1.0)
    assert err.value.path == ("sigma",)


def test_formula_and_basis_sigma():
    r = fit_explicit("a + b*x", {"x": XS.tolist()}, L.tolist(), {"a": 0.0, "b": 1.0},
                     sigma=0.02)
    assert r.std == pytest.approx(0.02 * np.sqrt(np.diag(np.linalg.inv(A.T @ A))), rel=1e-6)
    b = fit_basis(XS, L, PolynomialBasis(1), sigma=0.02)
    c = fit_basis(XS, L, PolynomialBasis(1), covariance=build_covariance(6, Groups(6),
                                                                         sigma=0.02))
    assert b.std == pytest.approx(c.std, rel=1e-12)
    assert b.variance_factor.estimate == pytest.approx(r.variance_factor.estimate, rel=1e-6)


def test_point_models_sigma():
    t = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    rng = np.random.default_rng(7)
    P = np.c_[2 + 3 * np.cos(t), -1 + 3 * np.sin(t)] + rng.normal(0, 0.01, (10, 2))
    a = fit_point_model(Circle2D(), P, sigma=0.01)
    b = fit_point_model(Circle2D(), P, build_covariance(20, Groups.uniform(10, 2), sigma=0.01))
    assert a.values == pytest.approx(b.values, rel=1e-12)
    assert a.std == pytest.approx(b.std, rel=1e-10)
    # a circle of radius ρ through n evenly spread points: std of r = σ/√n (isotropic σ)
    assert a.std[2] == pytest.approx(0.01 / np.sqrt(10), rel=2e-2)
    line = fit_line2d(np.c_[XS, L], sigma=0.02)
    assert line.variance_factor.redundancy == 4


def test_gauss_helmert_sigma_equals_the_point_fit():
    from engine import fit_gauss_helmert

    t = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    P = np.c_[3 * np.cos(t), 3 * np.sin(t)] + np.random.default_rng(8).normal(0, 0.01, (8, 2))
    ref = fit_point_model(Circle2D(), P, sigma=0.01)
    m = Circle2D()
    r = fit_gauss_helmert(m.constraint, m.jacobian_x, m.jacobian_y, ref.values, P, sigma=0.01,
                          space=m.space())
    assert r.values == pytest.approx(ref.values, rel=1e-9, abs=1e-12)
    assert r.std == pytest.approx(ref.std, rel=1e-9)


@pytest.mark.slow  # a fresh interpreter
def test_import_engine_loads_neither_sympy_nor_numba():
    """Formulas need sympy and the sparse path numba; ``import engine`` loads neither."""
    import subprocess
    import sys

    code = ("import sys, engine, engine.models, engine.network; "
            "print(sorted(m for m in ('sympy', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
