"""Propagation through user formulas of uncertain inputs, first and second order (Förstner ch. 12
with the corrections of the notes).

The formulas are parsed by engine.expression.SafeExpression (the parser of
``/v1/fit/expression``: an AST whitelist turned into a sympy tree; nothing reaches eval or
sympify), which gives values and analytic gradients.

First order: y = f(μ), Σ_yy = JΣJᵀ.

Second order, for Gaussian inputs x ~ N(μ, Σ) and y ≈ f + Jₑ e + ½ eᵀHe:
E(yᵢ) = fᵢ(μ) + ½ tr(HᵢΣ) (12.12) and Cov(yᵢ, yⱼ) = JᵢΣJⱼᵀ + ½ tr(HᵢΣHⱼΣ). This is the
corrected (12.20)/(12.33): the text prints fᵀΣf + ¼tr²(FΣ) + 2tr(FΣFΣ), which overstates the
variance of x₁² + x₁x₂ by 43 %. It is exact for quadratic f; for other f the terms of the same
order σ⁴ that involve third and fourth derivatives are neglected.

SafeExpression differentiates only its own parsed formula (``derivative_expressions`` returns
the sympy trees of the first derivatives but offers no way to differentiate or compile such a
tree again), so the Hessian is computed by central differences of the analytic gradient:
Hᵢ[:, j] = (∇fᵢ(μ + hⱼeⱼ) − ∇fᵢ(μ − hⱼeⱼ)) / 2hⱼ with hⱼ = ε^⅓ max(|μⱼ|, σⱼ), symmetrised
(truncation error O(h²), relative error about 1e-10 for smooth f)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from engine.errors import InvalidInput, NonFiniteResult, Path
from engine.expression import SafeExpression, validate_names

from .common import Propagation, covariance_matrix, finite_array, std_of

MAX_INPUTS = 200
MAX_OUTPUTS = 50
ADEQUACY = 0.1      # |bias|/σ and the relative variance term above which linearisation is poor
_STEP = np.finfo(float).eps ** (1.0 / 3.0)


def hessians(formulas: Sequence[SafeExpression], names: Sequence[str], mean: np.ndarray,
             sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hessians (k×n×n) by central differences of the analytic gradients, and the steps."""
    n = len(names)
    h = _STEP * np.maximum(np.abs(mean), sigma)
    h[h == 0] = _STEP
    offsets = np.vstack([np.diag(h), -np.diag(h)])           # 2n points around μ
    env = {name: mean[j] + offsets[:, j] for j, name in enumerate(names)}
    out = np.empty((len(formulas), n, n))
    for i, f in enumerate(formulas):
        G = f.gradient(list(names), env)                      # (2n, n)
        if not np.all(np.isfinite(G)):
            raise NonFiniteResult("the gradient is not finite next to the mean (the Hessian "
                                  "cannot be formed there)", path=f.path)
        H = (G[:n] - G[n:]).T / (2.0 * h)[None, :]           # H[a, b] = ∂g_a/∂x_b
        out[i] = 0.5 * (H + H.T)
    return out, h


def propagate_expression(expressions: Sequence[str], names: Sequence[str], mean: Any,
                         covariance: Any, *, order: int = 1,
                         expression_paths: Sequence[Path] | None = None) -> Propagation:
    """Value, covariance (first or second order) and Jacobian of formulas of the inputs
    ``names`` with mean ``mean`` and covariance ``covariance`` (in the order of names)."""
    if order not in (1, 2):
        raise InvalidInput("order must be 1 or 2", path=("order",))
    names = validate_names(names, path=("names",))
    n, k = len(names), len(expressions)
    if not 1 <= n <= MAX_INPUTS:
        raise InvalidInput(f"give 1 to {MAX_INPUTS} input names, got {n}", path=("names",))
    if not 1 <= k <= MAX_OUTPUTS:
        raise InvalidInput(f"give 1 to {MAX_OUTPUTS} expressions, got {k}",
                           path=("expressions",))
    paths = list(expression_paths or [("expressions", i) for i in range(k)])
    mu = finite_array(mean, ("mean",), "mean", (n,))
    S = covariance_matrix(covariance, n, ("covariance",))
    formulas = [SafeExpression(text, names, path=p) for text, p in zip(expressions, paths,
                                                                         strict=True)]
    env = dict(zip(names, mu, strict=True))
    value = np.array([float(f.evaluate(env)) for f in formulas])
    for f, v in zip(formulas, value, strict=True):
        if not np.isfinite(v):
            raise NonFiniteResult(f"the expression is not finite at the mean ({v})", path=f.path)
    J = np.vstack([f.gradient(list(names), env)[0] for f in formulas])
    bad = np.argwhere(~np.isfinite(J))
    if bad.size:
        i, j = (int(a) for a in bad[0])
        raise NonFiniteResult(f"the derivative with respect to {names[j]!r} is not finite at "
                              "the mean", path=formulas[i].path)
    C1 = J @ S @ J.T
    C1 = 0.5 * (C1 + C1.T)
    order_text = ("first order, JΣJᵀ" if order == 1 else
                  "second order, JΣJᵀ + ½[tr(HᵢΣHⱼΣ)]ᵢⱼ for Gaussian inputs (exact for "
                  "quadratic formulas; terms of order σ⁴ with third and higher derivatives "
                  "are neglected)")
    outputs = "[f1]" if k == 1 else ("[f1, f2]" if k == 2 else f"[f1, …, f{k}]")
    text = (f"value: fᵢ(μ) for the expressions in the given order; covariance: of {outputs}, "
            f"{order_text}. jacobian: ∂fᵢ/∂(inputs in the order of names "
            f"[{', '.join(names)}]).")
    extras: dict[str, Any] = {"order": order, "names": list(names), "mean": value,
                              "first_order": {"covariance": C1, "std": std_of(C1)}}
    if order == 1:
        return Propagation(value, C1, J, text, extras)
    H, steps = hessians(formulas, names, mu, np.sqrt(np.diag(S)))
    HS = H @ S                                                 # (k, n, n)
    bias = 0.5 * np.trace(HS, axis1=1, axis2=2)
    C2 = C1 + 0.5 * np.einsum("iab,jba->ij", HS, HS)
    C2 = 0.5 * (C2 + C2.T)
    s2 = std_of(C2)
    with np.errstate(divide="ignore", invalid="ignore"):
        relative_bias = np.where(s2 > 0, np.abs(bias) / s2, 0.0)
        variance_term = np.where(np.diag(C1) > 0, (np.diag(C2) - np.diag(C1)) / np.diag(C1),
                                 np.where(np.diag(C2) > 0, np.inf, 0.0))
    extras.update({
        "mean": value + bias, "bias": bias, "hessians": H,
        "hessian_method": "central differences of the analytic gradient of SafeExpression "
                          "(steps hⱼ = ε^⅓·max(|μⱼ|, σⱼ)), symmetrised",
        "hessian_steps": steps,
        "linearization": {
            "relative_bias": relative_bias,
            "relative_variance_term": variance_term,
            "adequate": bool(np.all(relative_bias < ADEQUACY)
                             and np.all(variance_term < ADEQUACY)),
            "description": "relative_bias = |½ tr(HᵢΣ)| / σᵢ (second order); "
                           "relative_variance_term = ½ tr(HᵢΣHᵢΣ) / JᵢΣJᵢᵀ (null when the "
                           "first-order variance is 0); adequate when "
                           f"both are below {ADEQUACY:g} for every expression, i.e. the "
                           "first-order result is then good enough"}})
    extras["first_order"]["mean"] = value
    return Propagation(value, C2, J, text, extras)
