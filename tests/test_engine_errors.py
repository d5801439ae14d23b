"""Bad input at the engine level: every problem is named, none becomes a NaN estimate."""

import numpy as np
import pytest

from engine.covariance import build_covariance
from engine.errors import (
    InvalidCovariance,
    InvalidInput,
    NonFiniteResult,
    NotConverged,
    NotEnoughObservations,
    RankDeficient,
    SingularConstraints,
)
from engine.expression_fit import fit_explicit, fit_implicit
from engine.gauss_markov import adjust_linear
from engine.groups import Groups

A4 = np.c_[np.ones(4), [0.0, 1.0, 2.0, 3.0]]
L4 = np.array([0.1, 1.1, 1.9, 3.2])


def test_rank_deficiency_names_the_combination():
    A = np.c_[np.ones(5), np.arange(5.0), np.arange(5.0) * 2]
    with pytest.raises(RankDeficient) as e:
        adjust_linear(A, np.arange(5.0), parameter_names=["offset", "slope", "slope2"])
    null = e.value.extra["null_space"]
    assert len(null) == 1
    combo = null[0]
    assert set(combo) == {"slope", "slope2"}
    assert combo["slope"] / combo["slope2"] == pytest.approx(-2.0)
    assert "slope" in e.value.detail and "slope2" in e.value.detail
    assert e.value.code == "rank_deficient"


def test_a_parameter_without_observations_is_named():
    A = np.c_[np.ones(4), np.zeros(4)]
    with pytest.raises(RankDeficient) as e:
        adjust_linear(A, L4, parameter_names=["a", "b"])
    assert e.value.extra["null_space"] == [{"b": 1.0}]


def test_two_independent_null_directions():
    A = np.c_[np.ones(6), np.ones(6), np.arange(6.0), np.arange(6.0)]
    with pytest.raises(RankDeficient) as e:
        adjust_linear(A, np.arange(6.0))
    assert len(e.value.extra["null_space"]) == 2


def test_shape_and_value_errors():
    with pytest.raises(InvalidInput) as e:
        adjust_linear(A4, L4[:3])
    assert e.value.path == ("observations",)
    bad = A4.copy()
    bad[2, 1] = np.inf
    with pytest.raises(InvalidInput) as e:
        adjust_linear(bad, L4)
    assert e.value.path == ("design_matrix", 2, 1)
    with pytest.raises(InvalidInput) as e:
        adjust_linear(A4, [0.1, np.nan, 1, 2])
    assert e.value.path == ("observations", 1)
    with pytest.raises(NotEnoughObservations):
        adjust_linear(A4[:1], L4[:1])
    with pytest.raises(InvalidInput):
        adjust_linear(A4, L4, parameter_names=["a", "a"])
    with pytest.raises(InvalidInput):
        adjust_linear(A4, L4, parameters_of_interest=["nope"])


@pytest.mark.parametrize("kwargs, path", [
    ({"sigma": -1.0}, ("covariance", "sigma")),
    ({"sigma": 0.0}, ("covariance", "sigma")),
    ({"sigmas": [1, 1, 0, 1]}, ("covariance", "sigmas", 2)),
    ({"sigmas": [1, 1, 1]}, ("covariance", "sigmas")),
    ({"matrix": [[1, 2, 0, 0], [2, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
     ("covariance", "matrix")),
    ({"matrix": [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
     ("covariance", "matrix")),
    ({"matrix": np.eye(3)}, ("covariance", "matrix")),
])
def test_covariance_errors(kwargs, path):
    with pytest.raises((InvalidCovariance, InvalidInput)) as e:
        build_covariance(4, Groups(4), **kwargs)
    assert e.value.path == path


def test_block_errors():
    g = Groups(4, [[0, 1], [2, 3]])
    with pytest.raises(InvalidInput) as e:
        build_covariance(4, g, blocks=[np.eye(2)])
    assert e.value.path == ("covariance", "blocks")
    with pytest.raises(InvalidInput) as e:
        build_covariance(4, g, blocks=[np.eye(2), np.eye(3)])
    assert e.value.path == ("covariance", "blocks", 1)
    with pytest.raises(InvalidCovariance) as e:
        build_covariance(4, g, blocks=[np.eye(2), [[1, 3], [3, 1]]])
    assert e.value.path == ("covariance", "blocks", 1)


def test_groups_must_partition():
    with pytest.raises(InvalidInput) as e:
        Groups(4, [[0, 1], [1, 2, 3]])
    assert e.value.path == ("groups", 1, 0)
    with pytest.raises(InvalidInput):
        Groups(4, [[0, 1], [2]])
    with pytest.raises(InvalidInput) as e:
        Groups(4, [[0, 1], [2, 7]])
    assert e.value.path == ("groups", 1, 1)


def test_zero_redundancy_returns_the_estimate_without_tests():
    r = adjust_linear(A4[:2], L4[:2])
    np.testing.assert_allclose(r.values, [0.1, 1.0])
    assert r.variance_factor.estimate is None and r.variance_factor.reason
    assert r.covariance_empirical is None
    assert not r.diagnostics.available.any()
    assert set(r.diagnostics.reasons) == {0, 1}
    assert r.summary.verdict == "unchecked"
    np.testing.assert_allclose(r.diagnostics.redundancy, [0, 0], atol=1e-12)


def test_one_uncontrolled_observation_is_marked_and_makes_the_result_weak():
    # the third parameter is determined by observation 4 alone
    A = np.c_[np.ones(5), np.arange(5.0), [0, 0, 0, 0, 1.0]]
    r = adjust_linear(A, [0.0, 1.1, 1.9, 3.1, 7.0])
    assert list(np.flatnonzero(~r.diagnostics.available)) == [4]
    assert np.isnan(r.diagnostics.mdb[4]) and np.isfinite(r.diagnostics.mdb[:4]).all()
    assert r.summary.verdict == "weak"
    assert r.summary.min_redundancy_number.at == 4
    assert r.summary.min_redundancy_number.acceptable is False


MGH09_X = [4, 2, 1, 0.5, 0.25, 0.167, 0.125, 0.1, 0.0833, 0.0714, 0.0625]
MGH09_Y = [0.1957, 0.1947, 0.1735, 0.16, 0.0844, 0.0627, 0.0456, 0.0342, 0.0323, 0.0235,
           0.0246]


def test_non_convergence_is_reported_with_history():
    with pytest.raises(NotConverged) as e:
        fit_explicit("b1*(x**2+x*b2) / (x**2+x*b3+b4)", {"x": MGH09_X}, MGH09_Y,
                     {"b1": 25, "b2": 39, "b3": 41.5, "b4": 39}, max_iterations=3)
    history = e.value.extra["history"]
    assert len(history) >= 3 and history[0]["iteration"] == 0
    assert all(np.isfinite(h["omega"]) for h in history)


def test_non_finite_model_is_named():
    with pytest.raises(NonFiniteResult) as e:
        fit_explicit("log(b*x)", {"x": [1.0, 2.0, 3.0]}, [0.0, 0.7, 1.1], {"b": -1.0})
    assert "b=-1" in e.value.detail


def test_unused_parameter_and_name_clash():
    with pytest.raises(InvalidInput) as e:
        fit_explicit("a*x", {"x": [1.0, 2.0, 3.0]}, [1.0, 2.0, 3.0], {"a": 1.0, "b": 2.0})
    assert e.value.path == ("start", "b")
    with pytest.raises(InvalidInput):
        fit_explicit("a*x", {"x": [1.0, 2.0, 3.0], "a": [1, 2, 3]}, [1.0, 2.0, 3.0], {"a": 1.0})


def test_gauss_helmert_with_all_observations_fixed_is_singular():
    cov = build_covariance(8, Groups.uniform(4, 2), sigma=0.0, allow_singular=True)
    with pytest.raises(SingularConstraints) as e:
        fit_implicit("(x-xc)**2+(y-yc)**2-r**2", {"x": [1, 0, -1, 0], "y": [0, 1, 0, -1]},
                     {"xc": 0.1, "yc": 0.0, "r": 1.0}, covariance=cov)
    assert e.value.path == ("observed", 0)


def test_exact_data_with_model_values_near_zero_converge():
    t = np.linspace(0, 1, 10)

    def f(b):
        return b[0] * np.sin(b[1] * t) - 0.3 * np.sin(2 * t)

    def jac(b):
        return np.c_[np.sin(b[1] * t), b[0] * t * np.cos(b[1] * t)]

    from engine.gauss_markov import fit_nonlinear
    r = fit_nonlinear(f, jac, [0.35, 1.8], np.zeros(10))
    np.testing.assert_allclose(r.values, [0.3, 2.0], atol=1e-12)
    assert r.convergence.converged


def test_singular_constraint_path_names_the_point():
    from engine.models.base import fit_point_model
    from engine.models.circle2d import Circle2D
    cov = build_covariance(8, Groups.uniform(4, 2), sigmas=[0.1] * 6 + [0, 0],
                           allow_singular=True)
    with pytest.raises(SingularConstraints) as e:
        fit_point_model(Circle2D(), [[1, 0], [0, 1], [-1, 0], [0, -1.1]], cov)
    assert e.value.path == ("points", 3)


def test_http_statuses_are_mapped_in_the_app_not_the_engine():
    import engine.errors as errors
    from app.problems import engine_status

    classes = [c for c in vars(errors).values()
               if isinstance(c, type) and issubclass(c, errors.EngineError)]
    assert len(classes) >= 10
    for cls in classes:
        assert not hasattr(cls, "status"), f"{cls.__name__} carries an HTTP status"
        expected = 413 if cls.code == "limit_exceeded" else 422
        assert engine_status(cls("x")) == expected, cls.__name__
