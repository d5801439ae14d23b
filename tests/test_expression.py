"""Tests for engine.expression: values, gradients, broadcasting, and hostile input."""

from __future__ import annotations

import math
import random
import time
import warnings

import numpy as np
import pytest
import sympy
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.errors import ExpressionError, InvalidInput
from engine.expression import ALLOWED_FUNCTIONS, CONSTANTS, SafeExpression

RNG = np.random.default_rng(20240611)


def central_differences(expr: SafeExpression, wrt: list[str], env: dict) -> np.ndarray:
    """Gradient by central differences, one column per name (arrays perturbed elementwise;
    every row depends only on its own elements, so this gives the per-row partials)."""
    n = max((np.size(v) for v in env.values()), default=1)
    out = np.zeros((n, len(wrt)))
    for j, name in enumerate(wrt):
        value = np.asarray(env[name], dtype=float)
        h = 1e-5 * (1.0 + np.abs(value))
        up = expr.evaluate({**env, name: value + h})
        down = expr.evaluate({**env, name: value - h})
        out[:, j] = np.broadcast_to((up - down) / (2 * h), (n,))
    return out


def assert_gradient_matches(expr: SafeExpression, wrt: list[str], env: dict) -> None:
    analytic = expr.gradient(wrt, env)
    numeric = central_differences(expr, wrt, env)
    assert analytic.shape == numeric.shape
    scale = np.maximum(np.abs(analytic), np.abs(numeric))
    assert np.all(np.abs(analytic - numeric) <= 1e-6 * scale + 1e-9), (analytic, numeric)


# -- values against hand-written numpy -----------------------------------------------------

X = np.array([0.5, 1.0, 2.0, 3.5, 7.0])


def test_exponential_rise_value():
    e = SafeExpression("b1*(1-exp(-b2*x))", ["b1", "b2", "x"])
    got = e.evaluate({"b1": 2.5, "b2": 0.3, "x": X})
    np.testing.assert_allclose(got, 2.5 * (1 - np.exp(-0.3 * X)), rtol=1e-15)
    assert e.used_names == frozenset({"b1", "b2", "x"})
    assert e.names == ("b1", "b2", "x")


def test_nist_rational_value():
    text = "b1*(x**2+x*b2)/(x**2+x*b3+b4)"
    e = SafeExpression(text, ["b1", "b2", "b3", "b4", "x"])
    b1, b2, b3, b4 = 0.1928, 0.1913, 0.1231, 0.1361
    got = e.evaluate({"b1": b1, "b2": b2, "b3": b3, "b4": b4, "x": X})
    np.testing.assert_allclose(got, b1 * (X**2 + X * b2) / (X**2 + X * b3 + b4), rtol=1e-14)


def test_power_with_parameter_exponent_value():
    e = SafeExpression("b1*x**b2", ["b1", "b2", "x"])
    got = e.evaluate({"b1": 1.7, "b2": 0.42, "x": X})
    np.testing.assert_allclose(got, 1.7 * X**0.42, rtol=1e-15)


def test_atan2_abs_pi_unary_minus_value():
    e = SafeExpression("-atan2(y - yc, x - xc) + abs(x - xc)*pi - -y", ["x", "y", "xc", "yc"])
    y = np.array([1.0, -2.0, 0.5, 3.0, -1.5])
    got = e.evaluate({"x": X, "y": y, "xc": 2.0, "yc": 0.25})
    want = -np.arctan2(y - 0.25, X - 2.0) + np.abs(X - 2.0) * np.pi + y
    np.testing.assert_allclose(got, want, rtol=1e-14)


def test_all_functions_value():
    text = ("exp(a) + log(b) + sqrt(b) + sin(a) + cos(a) + tan(a) + asin(c) + acos(c) "
            "+ atan(a) + atan2(a, b) + sinh(a) + cosh(a) + tanh(a) + abs(-a)")
    e = SafeExpression(text, ["a", "b", "c"])
    a, b, c = 0.7, 2.3, -0.4
    want = (math.exp(a) + math.log(b) + math.sqrt(b) + math.sin(a) + math.cos(a)
            + math.tan(a) + math.asin(c) + math.acos(c) + math.atan(a) + math.atan2(a, b)
            + math.sinh(a) + math.cosh(a) + math.tanh(a) + abs(-a))
    assert e.evaluate({"a": a, "b": b, "c": c}) == pytest.approx(want, rel=1e-14)
    assert set(ALLOWED_FUNCTIONS) == {"exp", "log", "sqrt", "sin", "cos", "tan", "asin",
                                      "acos", "atan", "atan2", "sinh", "cosh", "tanh", "abs"}


def test_implicit_circle_value():
    e = SafeExpression("(x-xc)**2+(y-yc)**2-r**2", ["x", "y", "xc", "yc", "r"])
    y = np.array([0.0, 1.0, 2.0, -1.0, 4.0])
    got = e.evaluate({"x": X, "y": y, "xc": 1.0, "yc": 2.0, "r": 3.0})
    np.testing.assert_allclose(got, (X - 1) ** 2 + (y - 2) ** 2 - 9, rtol=1e-15)


def test_constant_folding_and_precedence():
    e = SafeExpression("2**-1 + 3*2**2 - 10/4 + 1/3 + -2**2 + x", ["x"])
    assert e.evaluate({"x": 0.0}) == pytest.approx(0.5 + 12 - 2.5 + 1 / 3 - 4, rel=1e-15)
    assert e.evaluate({"x": 1.0}) == pytest.approx(0.5 + 12 - 2.5 + 1 / 3 - 4 + 1, rel=1e-15)


def test_float_constants_keep_full_precision():
    e = SafeExpression("x*0.0066943799901413165 + 1/3", ["x"])
    assert float(e.evaluate({"x": 1.0})) == 0.0066943799901413165 + 1 / 3


def test_pi_is_a_constant_unless_declared():
    assert CONSTANTS["pi"] is sympy.pi
    assert float(SafeExpression("pi", []).evaluate({})) == math.pi
    assert float(SafeExpression("2*pi*x", ["x"]).evaluate({"x": 0.5})) == pytest.approx(math.pi)
    declared = SafeExpression("pi*x", ["pi", "x"])
    assert declared.used_names == frozenset({"pi", "x"})
    assert float(declared.evaluate({"pi": 3.0, "x": 2.0})) == 6.0


def test_constant_formula_evaluates():
    e = SafeExpression("2*3+1", ["b1"])
    assert e.used_names == frozenset()
    got = e.evaluate({})
    assert isinstance(got, np.ndarray) and got.dtype == np.float64 and float(got) == 7.0
    assert e.gradient(["b1"], {}).tolist() == [[0.0]]


def test_non_finite_values_are_returned_without_warnings():
    e = SafeExpression("log(b1)*x + sqrt(b2) + 1/(x - 1)", ["b1", "b2", "x"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = e.evaluate({"b1": -1.0, "b2": 4.0, "x": np.array([1.0, 2.0])})
        grad = e.gradient(["b1", "b2", "x"], {"b1": -1.0, "b2": -4.0, "x": np.array([1.0])})
    assert np.isnan(got).all()
    assert not np.isfinite(grad).all()


# -- gradients against central differences -------------------------------------------------

GRADIENT_CASES = [
    ("b1*(1-exp(-b2*x))", {"b1": 2.0, "b2": 0.4}),
    ("b1*(x**2+x*b2)/(x**2+x*b3+b4)", {"b1": 0.19, "b2": 0.19, "b3": 0.12, "b4": 0.14}),
    ("b1*x**b2", {"b1": 1.3, "b2": 0.7}),
    ("b1/(1+exp(b2-b3*x))", {"b1": 5.0, "b2": 1.2, "b3": 0.8}),
    ("atan2(b1 - x, b2 + x) + sqrt(b1**2 + x**2) - abs(b2 - x)", {"b1": 0.7, "b2": 12.0}),
    ("log(b1*x) + sin(b2*x)*cos(b1) - tan(b2/10) + sinh(b2/x) - cosh(b1) + tanh(x*b2)",
     {"b1": 1.5, "b2": 0.3}),
    ("asin(b1/(x+2)) + acos(b2/(x+3)) + atan(b1*b2*x)", {"b1": 0.8, "b2": -1.1}),
    ("-b1**-2 + b2**3/x - pi*b1*x**0.5 + 2**b2", {"b1": 1.7, "b2": 0.6}),
    ("(b1*x+b2)**(b1*x)", {"b1": 0.9, "b2": 1.4}),
    ("exp(-((x-b1)/b2)**2/2)/(b2*sqrt(2*pi))", {"b1": 3.0, "b2": 1.5}),
]


@pytest.mark.parametrize(("text", "params"), GRADIENT_CASES)
def test_gradient_matches_central_differences(text, params):
    names = [*params, "x"]
    e = SafeExpression(text, names)
    for _ in range(3):
        scaled = {k: v * RNG.uniform(0.9, 1.1) for k, v in params.items()}
        env = {**scaled, "x": RNG.uniform(0.5, 4.0, size=6)}
        assert_gradient_matches(e, names, env)


def test_gradient_of_implicit_model_wrt_observations_and_parameters():
    e = SafeExpression("(x-xc)**2+(y-yc)**2-r**2", ["x", "y", "xc", "yc", "r"])
    x, y = RNG.uniform(-3, 3, size=8), RNG.uniform(-3, 3, size=8)
    env = {"x": x, "y": y, "xc": 0.3, "yc": -0.2, "r": 2.0}
    grad = e.gradient(["x", "y", "xc", "yc", "r"], env)
    # hand-written partials
    np.testing.assert_allclose(grad[:, 0], 2 * (x - 0.3), rtol=1e-14)
    np.testing.assert_allclose(grad[:, 1], 2 * (y + 0.2), rtol=1e-14)
    np.testing.assert_allclose(grad[:, 2], -2 * (x - 0.3), rtol=1e-14)
    np.testing.assert_allclose(grad[:, 3], -2 * (y + 0.2), rtol=1e-14)
    np.testing.assert_allclose(grad[:, 4], np.full(8, -4.0), rtol=1e-14)
    assert_gradient_matches(e, ["x", "y", "xc", "yc", "r"], env)


positive = st.floats(min_value=0.2, max_value=5.0, allow_nan=False, allow_infinity=False)
abscissae = st.lists(st.floats(min_value=0.1, max_value=10.0), min_size=1, max_size=8)


@settings(max_examples=60, deadline=None)
@given(b1=positive, b2=st.floats(min_value=0.01, max_value=2.0), x=abscissae)
def test_property_exponential_rise_gradient(b1, b2, x):
    e = SafeExpression("b1*(1-exp(-b2*x))", ["b1", "b2", "x"])
    env = {"b1": b1, "b2": b2, "x": np.array(x)}
    assert_gradient_matches(e, ["b1", "b2", "x"], env)
    grad = e.gradient(["b1", "b2"], env)
    xs = np.array(x)
    np.testing.assert_allclose(grad[:, 0], 1 - np.exp(-b2 * xs), rtol=1e-12)
    np.testing.assert_allclose(grad[:, 1], b1 * xs * np.exp(-b2 * xs), rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(b1=positive, b2=positive, b3=positive, b4=positive, x=abscissae)
def test_property_rational_gradient(b1, b2, b3, b4, x):
    e = SafeExpression("b1*(x**2+x*b2)/(x**2+x*b3+b4)", ["b1", "b2", "b3", "b4", "x"])
    assert_gradient_matches(e, ["b1", "b2", "b3", "b4", "x"],
                            {"b1": b1, "b2": b2, "b3": b3, "b4": b4, "x": np.array(x)})


@settings(max_examples=60, deadline=None)
@given(xc=st.floats(-1, 1), yc=st.floats(-1, 1),
       angle=st.lists(st.floats(0, 2 * math.pi), min_size=1, max_size=6),
       radius=st.floats(0.5, 5.0))
def test_property_distance_and_direction_gradient(xc, yc, angle, radius):
    e = SafeExpression("sqrt((x-xc)**2+(y-yc)**2) + atan2(y-yc, x-xc)", ["x", "y", "xc", "yc"])
    a = np.array(angle)
    env = {"x": xc + radius * np.cos(a) + 0.1, "y": yc + radius * np.sin(a), "xc": xc,
           "yc": yc}
    # stay away from the branch cut of atan2 (negative x-axis)
    if np.any(np.abs(np.sin(a)) * radius < 0.05):
        return
    assert_gradient_matches(e, ["x", "y", "xc", "yc"], env)


def test_derivative_expressions():
    e = SafeExpression("b1*x + c", ["b1", "c", "x"])
    d_b1, d_c, d_x = e.derivative_expressions(["b1", "c", "x"])
    assert d_b1 == sympy.Symbol("x")
    assert d_c == 1
    assert d_x == sympy.Symbol("b1")
    with pytest.raises(InvalidInput):
        e.derivative_expressions(["nope"])


# -- broadcasting -------------------------------------------------------------------------

def test_scalar_parameters_broadcast_with_vector_variables():
    e = SafeExpression("b1 + b2*x", ["b1", "b2", "x"])
    got = e.evaluate({"b1": 1.0, "b2": 2.0, "x": np.arange(4.0)})
    assert got.shape == (4,) and got.tolist() == [1.0, 3.0, 5.0, 7.0]
    grad = e.gradient(["b1", "b2"], {"b1": 1.0, "b2": 2.0, "x": np.arange(4.0)})
    assert grad.shape == (4, 2)
    assert grad[:, 0].tolist() == [1.0] * 4
    assert grad[:, 1].tolist() == [0.0, 1.0, 2.0, 3.0]


def test_constant_partials_are_broadcast_to_rows():
    e = SafeExpression("c", ["c", "x"])
    grad = e.gradient(["c", "x"], {"c": 2.0, "x": np.linspace(0, 1, 5)})
    assert grad.shape == (5, 2)
    assert grad[:, 0].tolist() == [1.0] * 5 and grad[:, 1].tolist() == [0.0] * 5
    assert e.evaluate({"c": 2.0, "x": np.zeros(5)}).tolist() == [2.0] * 5
    e2 = SafeExpression("b1*x", ["b1", "x"])
    grad2 = e2.gradient(["b1"], {"b1": 3.0, "x": np.array([1.0, 2.0, 3.0])})
    assert grad2.tolist() == [[1.0], [2.0], [3.0]]


def test_all_scalar_inputs_give_one_row():
    e = SafeExpression("b1*x", ["b1", "x"])
    assert e.evaluate({"b1": 2.0, "x": 3.0}).shape == ()
    assert e.gradient(["b1", "x"], {"b1": 2.0, "x": 3.0}).tolist() == [[3.0, 2.0]]
    assert e.gradient([], {"b1": 2.0, "x": np.ones(3)}).shape == (3, 0)


def test_gradient_is_cached_and_stable():
    e = SafeExpression("b1*exp(b2*x)", ["b1", "b2", "x"])
    env = {"b1": 2.0, "b2": -0.5, "x": np.array([0.0, 1.0])}
    first = e.gradient(["b2", "b1"], env)
    second = e.gradient(["b2", "b1"], env)
    np.testing.assert_array_equal(first, second)
    np.testing.assert_allclose(first[:, 0], 2.0 * np.array([0.0, 1.0]) * np.exp(-0.5 * np.array(
        [0.0, 1.0])), rtol=1e-15)
    np.testing.assert_allclose(first[:, 1], np.exp(-0.5 * np.array([0.0, 1.0])), rtol=1e-15)


def test_bad_environments():
    e = SafeExpression("b1*x", ["b1", "x"])
    with pytest.raises(InvalidInput, match="b1"):
        e.evaluate({"x": 1.0})
    with pytest.raises(InvalidInput, match="lengths"):
        e.evaluate({"b1": np.ones(2), "x": np.ones(3)})
    with pytest.raises(InvalidInput, match="1-D"):
        e.evaluate({"b1": 1.0, "x": np.ones((2, 2))})
    with pytest.raises(InvalidInput, match="numeric"):
        e.evaluate({"b1": "one", "x": 1.0})
    with pytest.raises(InvalidInput, match="undeclared"):
        e.gradient(["b2"], {"b1": 1.0, "x": 1.0})


# -- hostile and invalid formulas ---------------------------------------------------------

NAMES = ["b1", "b2", "x"]

INVALID = [
    ("__import__('os').system('ls')", "__import__"),
    ("x.__class__", ".__class__"),
    ("().__class__.__bases__", "__bases__"),
    ("lambda: 1", "lambda"),
    ("[x for x in y]", "for"),
    ("x if b1 else b2", "if"),
    ("x < 1", "<"),
    ("open('f')", "open"),
    ("exp(x, 2)", "exp"),
    ("exp(x=1)", "x=1"),
    ("9**9**9", "**"),
    ("2**100000", "**"),
    ("x**1e6", "**"),
    ("(" * 10000 + "x" + ")" * 10000, "long"),
    ("(" * 41 + "x" + ")" * 41, "("),
    ("b1*x + " * 714 + "x", "long"),
    ("1e400", "1e400"),
    ('"abc"', "abc"),
    ("True", "True"),
    ("b1 @ x", "@"),
    ("x % 2", "%"),
    ("x // 2", "//"),
    ("x ^ 2", "^"),
    ("z*x", "z"),
    ("b1 * (x", "("),
    ("exp", "exp"),
    ("x(2)", "x"),
    ("1j*x", "1j"),
    ("not x", "not"),
    ("x[0]", "x[0]"),
    ("x / 0", "/"),
    ("log(0)*x", "log(0)"),
    ("exp(*x)", "*x"),
    ("atan2(x)", "atan2"),
    ("None", "None"),
    ("f'{x}'", "f'{x}'"),
    ("(b1 := 2)", "b1 := 2"),
]


@pytest.mark.parametrize(("text", "token"), INVALID, ids=[t[:30] for t, _ in INVALID])
def test_invalid_formulas_are_rejected_naming_the_token(text, token):
    start = time.perf_counter()
    with pytest.raises(ExpressionError) as info:
        SafeExpression(text, NAMES, path=("models", 2, "formula"))
    assert time.perf_counter() - start < 2.0
    err = info.value
    assert err.code == "invalid_expression"
    assert err.path == ("models", 2, "formula")
    assert token in err.detail


def test_messages_give_token_and_column():
    with pytest.raises(ExpressionError) as info:
        SafeExpression("x.__class__", NAMES)
    assert info.value.detail == "attribute access is not allowed ('.__class__' at column 1)"
    assert info.value.extra == {"token": ".__class__", "position": 1}
    with pytest.raises(ExpressionError) as info:
        SafeExpression("b1 * (x", NAMES)
    assert info.value.extra["position"] == 6 and "column 6" in info.value.detail
    with pytest.raises(ExpressionError) as info:
        SafeExpression("b1 + x % 2", NAMES)
    assert info.value.extra == {"token": "%", "position": 8}
    with pytest.raises(ExpressionError) as info:
        SafeExpression("b1*x + zz", NAMES)
    assert info.value.extra["token"] == "zz" and info.value.extra["position"] == 8
    assert "b1, b2, x" in info.value.detail
    with pytest.raises(ExpressionError) as info:
        SafeExpression("__import__('os')", NAMES)
    assert "dunder" in info.value.detail


def test_huge_power_is_rejected_quickly():
    for text in ["9**9**9", "x**9**9", "((2*x)**900)**900**900", "x**-(2**11)"]:
        start = time.perf_counter()
        with pytest.raises(ExpressionError, match=r"exponent|not finite"):
            SafeExpression(text, NAMES)
        assert time.perf_counter() - start < 2.0
    # a non-literal exponent is never simplified into a constant: numeric overflow only
    start = time.perf_counter()
    e = SafeExpression("9**(x-x+9**9)", NAMES)
    assert float(e.evaluate({"x": 1.0})) == math.inf
    assert time.perf_counter() - start < 2.0


def test_large_but_allowed_exponents_do_not_hang():
    start = time.perf_counter()
    e = SafeExpression("(((x**1000)**1000)**1000)**1000 + 2**900", NAMES)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        value = e.evaluate({"x": 1.0})
        grad = e.gradient(["x"], {"x": 1.0})
    assert float(value) == 1.0 + 2.0**900
    assert grad[0, 0] == pytest.approx(1e12)
    assert time.perf_counter() - start < 2.0


def test_empty_and_whitespace_formulas():
    for text in ["", "   ", "\n"]:
        with pytest.raises(ExpressionError, match="empty"):
            SafeExpression(text, NAMES)


def test_limits_on_size_and_depth():
    with pytest.raises(ExpressionError, match="too large"):
        SafeExpression("+".join(["x"] * 250), NAMES)  # 499 nodes, depth 250
    with pytest.raises(ExpressionError, match="nested too deeply"):
        SafeExpression("+".join(["x"] * 70), NAMES)
    with pytest.raises(ExpressionError, match="too large"):
        SafeExpression("-" * 1990 + "x", NAMES)
    long_but_fine = SafeExpression("(" * 40 + "x" + ")" * 40, NAMES)
    assert float(long_but_fine.evaluate({"x": 2.0})) == 2.0


def test_non_string_formula():
    with pytest.raises(ExpressionError, match="string"):
        SafeExpression(42, NAMES)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["_x", "__x", "exp", "abs", "for", "lambda", "None", "a b", "",
                                  "1x", "x-y"])
def test_declared_names_are_validated(name):
    with pytest.raises(ExpressionError) as info:
        SafeExpression("1", ["b1", name])
    assert info.value.extra["token"] == name


def test_duplicate_declared_names_and_string_instead_of_list():
    with pytest.raises(ExpressionError, match="twice"):
        SafeExpression("x", ["x", "x"])
    with pytest.raises(ExpressionError, match="list"):
        SafeExpression("x", "x")


# -- compile cost --------------------------------------------------------------------------

def test_nested_formulas_compile_quickly():
    # nested transcendental functions make sympy's own sin/log/... take many seconds
    chain = "sqrt(sqrt(sin(tanh(log(sqrt(sqrt(tanh(sqrt(tanh(log(cos(log(cos(tanh(cos("
    text = chain + "sin(log(tanh(log(x*b1))))" + ")" * 16
    tower = "(b1*x+b2)**" * 50 + "x"
    for formula in [text, tower]:
        start = time.perf_counter()
        e = SafeExpression(formula, NAMES)
        e.evaluate({"b1": 2.0, "b2": 0.3, "x": np.linspace(1, 2, 10)})
        e.gradient(NAMES, {"b1": 2.0, "b2": 0.3, "x": np.linspace(1, 2, 10)})
        assert time.perf_counter() - start < 1.5


def _random_formula(rng: random.Random, depth: int) -> str:
    if depth <= 0 or rng.random() < 0.2:
        return rng.choice(["b1", "b2", "x", "2", "0.5", "pi", "3"])
    r = rng.random()
    if r < 0.5:
        op = rng.choice(["+", "-", "*", "/", "**"])
        return f"({_random_formula(rng, depth - 1)}{op}{_random_formula(rng, depth - 1)})"
    if r < 0.6:
        return "-" + _random_formula(rng, depth - 1)
    name = rng.choice(sorted(ALLOWED_FUNCTIONS))
    args = ", ".join(_random_formula(rng, depth - 1)
                     for _ in range(ALLOWED_FUNCTIONS[name].arity))
    return f"{name}({args})"


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), depth=st.integers(1, 12))
def test_random_formulas_compile_fast_or_fail_cleanly(seed, depth):
    text = _random_formula(random.Random(seed), depth)
    start = time.perf_counter()
    try:
        e = SafeExpression(text, NAMES)
    except ExpressionError:
        return
    env = {"b1": 0.7, "b2": 1.3, "x": np.array([0.25, 0.5, 2.0])}
    value = e.evaluate(env)
    grad = e.gradient(NAMES, env)
    assert value.shape == (3,) and grad.shape == (3, 3)
    assert time.perf_counter() - start < 1.5


def test_bound_functions_equal_evaluate_and_gradient():
    """``bound`` (variables fixed once, parameters from a vector) gives the numbers of
    ``evaluate``/``gradient`` with the full environment, and the analytic partials."""
    e = SafeExpression("b1*(1-exp(-b2*x)) + c", ["b1", "b2", "c", "x"])
    x = np.linspace(0.0, 5.0, 7)
    value, gradient = e.bound({"x": x}, ["b1", "b2", "c"], x.size)
    p = np.array([2.0, 0.7, -0.3])
    env = {"x": x, "b1": p[0], "b2": p[1], "c": p[2]}
    np.testing.assert_allclose(value(p), e.evaluate(env), rtol=1e-15)
    np.testing.assert_allclose(gradient(p), e.gradient(["b1", "b2", "c"], env), rtol=1e-15)
    expected = np.column_stack([1 - np.exp(-p[1] * x), p[0] * x * np.exp(-p[1] * x),
                                np.ones_like(x)])
    np.testing.assert_allclose(gradient(p), expected, rtol=1e-13)
    np.testing.assert_allclose(value(p), p[0] * (1 - np.exp(-p[1] * x)) + p[2], rtol=1e-13)


def test_bound_value_is_a_new_array_and_the_gradient_column_major():
    """The value is returned without a copy only when it is a new array: a formula that is
    a variable itself (with a parameter held by a prior) must not hand out the variable's
    array; the gradient's columns are contiguous (what the least-squares sweep reads)."""
    x = np.linspace(0.0, 1.0, 5)
    e = SafeExpression("x + 0*b", ["b", "x"])
    value, gradient = e.bound({"x": x}, ["b"], x.size)
    v = value(np.array([3.0]))
    assert v is not x and not np.shares_memory(v, x)
    np.testing.assert_array_equal(v, x)
    e = SafeExpression("b1*exp(-b2*x)", ["b1", "b2", "x"])
    value, gradient = e.bound({"x": x}, ["b1", "b2"], x.size)
    v1, v2 = value(np.array([1.0, 2.0])), value(np.array([1.0, 2.0]))
    assert v1 is not v2
    G = gradient(np.array([1.0, 2.0]))
    assert G.flags.f_contiguous
    np.testing.assert_allclose(G, np.column_stack([np.exp(-2 * x), -x * np.exp(-2 * x)]),
                               rtol=1e-14)
