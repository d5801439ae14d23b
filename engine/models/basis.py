"""Linear combinations of basis functions of one variable x (Horn 2.2, 2.4–2.6), estimated in
the linear Gauss–Markov model (``adjust_linear``: full self-diagnosis per observation) with
predictions and their confidence and prediction bands.

- Polynomials (Horn 2.4) in the Chebyshev basis on the data range scaled to [−1, 1]. Horn's
  normal equations with raw powers x^j are unusable: their condition is cond(V)² with V the
  Vandermonde matrix (the notes: 9e34 at degree 6 on [0, 1000]); with the scaled Chebyshev
  basis the design is nearly orthogonal and is solved by QR (never normal equations). The
  coefficients of the powers of the scaled variable t, and of x itself when a bound on the
  rounding error of the conversion (``PolynomialBasis.monomial_error_bound``) guarantees at
  least 8 correct digits in each, are reported with their covariance (exact linear maps).
- Sines and cosines at given, not necessarily harmonic, frequencies (Horn 2.6), with an
  optional constant: a0 + Σ a_j cos(ω_j (x − x_o)) + b_j sin(ω_j (x − x_o)); amplitudes and
  phases follow. Horn's closed-form sums (brackets missing as printed) are not
  needed: the design matrix is factorised directly.
- Exponentials with given rates (Horn 2.5, bases s_j = e^{r_j}): Σ a_j exp(r_j (x − x_o)).

A duplicate frequency or rate (or any other linear dependence of the basis on the given x,
e.g. a sine at the Nyquist frequency of a uniform grid) is a ``RankDeficient`` that names the
basis functions involved."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev
from scipy import stats

from ..covariance import ObservationCovariance, covariance_or_sigma
from ..errors import InvalidInput, RankDeficient
from ..gauss_markov import adjust_linear, as_vector
from ..geometry import ModelGeometry
from ..groups import Groups
from ..priors import ParameterPrior, split_prior
from ..problem import LinearProblem
from ..result import EstimationResult, TestOptions
from .base import GeometryBlock, present


@dataclass(frozen=True)
class BasisGeometry(ModelGeometry):
    """A basis-function fit: ``coefficients`` (with the condition numbers), for polynomials
    ``scaled_power`` and ``monomial``, for Fourier series ``amplitude_phase``; ``basis``: the
    kind of basis; ``prediction``: the fitted function at ``predict_at`` (see ``predict``)."""

    model = "basis"
    block_names = ("coefficients", "scaled_power", "monomial", "amplitude_phase")
    basis: str
    prediction: dict | None = None

# the monomial coefficients of x are reported when their error bound guarantees at least this
# many correct significant digits in every coefficient (half of double precision's 16)
MONOMIAL_DIGITS = 8.0
EPS = np.finfo(float).eps


def _duplicates(values: np.ndarray, given: np.ndarray, what: str, unit: str,
                names: list[list[str]], path: tuple) -> None:
    """Refuse values that coincide (within rounding): their basis functions are equal (up to
    sign: a negative frequency repeats the positive one)."""
    values = [float(v) for v in values]      # Python floats: a difference beyond range is inf
    for i in range(len(values)):
        for j in range(i):
            if abs(values[i] - values[j]) <= 1e-12 * max(abs(values[i]), abs(values[j]), 1e-300):
                # the second function of a (cos, sin) pair is odd: sin(−ωx) = −sin(ωx)
                flip = float(np.sign(given[i]) * np.sign(given[j])) or 1.0
                signs = [1.0] + [flip] * (len(names[i]) - 1)
                combos = [{a: 1.0, b: -sg} for a, b, sg in zip(names[j], names[i], signs,
                                                                strict=True)]
                listed = "; ".join(f"{a} {'-' if sg > 0 else '+'} {b}" for a, b, sg in zip(
                    names[j], names[i], signs, strict=True))
                raise RankDeficient(
                    f"the basis is rank deficient: {what} {given[i]:.12g}{unit} repeats entry "
                    f"{j} ({given[j]:.12g}{unit}), so their basis functions are identical up to "
                    f"sign and the observations cannot separate their coefficients ({listed} "
                    "undetermined); give each only once", path=(*path, i), null_space=combos)


class PolynomialBasis:
    """y = Σ_{k=0}^{K} c_k T_k(t), t = (2x − (x_min + x_max))/(x_max − x_min)."""

    kind = "polynomial"

    def __init__(self, degree: int, domain: tuple[float, float] | None = None) -> None:
        if not isinstance(degree, (int, np.integer)) or degree < 0:
            raise InvalidInput(f"degree must be a non-negative integer, got {degree}",
                               path=("basis", "degree"))
        self.degree = int(degree)
        self.domain = domain

    def prepare(self, x: np.ndarray) -> None:
        distinct = np.unique(x).size
        if distinct < self.degree + 1:
            raise RankDeficient(
                f"a polynomial of degree {self.degree} needs at least {self.degree + 1} "
                f"distinct abscissae, x has {distinct}: the coefficients are undetermined",
                path=("x",))
        if self.domain is None:
            self.domain = (float(x.min()), float(x.max()))

    def _scale(self) -> tuple[float, float]:
        a, b = self.domain
        m, h = 0.5 * (a + b), 0.5 * (b - a)
        return m, (h if h > 0 else 1.0)

    def design(self, x: np.ndarray) -> np.ndarray:
        m, h = self._scale()
        return chebyshev.chebvander((x - m) / h, self.degree)

    @property
    def names(self) -> list[str]:
        return [f"c{k}" for k in range(self.degree + 1)]

    def description(self) -> str:
        a, b = self.domain
        return (f"Chebyshev coefficients c_k of y(x) = Σ_k c_k T_k(t), k = 0…{self.degree}, "
                f"T_k the Chebyshev polynomials of the first kind and t = (2x − (x_min + "
                f"x_max))/(x_max − x_min) on the data range [x_min, x_max] = [{a:.12g}, "
                f"{b:.12g}]; order [{', '.join(self.names)}]")

    def scaled_power_matrix(self) -> np.ndarray:
        """P with (coefficients of t^j) = P c."""
        K = self.degree + 1
        P = np.zeros((K, K))
        for k in range(K):
            e = np.zeros(K)
            e[k] = 1.0
            p = chebyshev.cheb2poly(e)
            P[:p.size, k] = p
        return P

    def shift_matrix(self) -> np.ndarray:
        """S with (coefficients of x^j) = S (coefficients of t^k): t^k = ((x − m)/h)^k
        expanded binomially."""
        m, h = self._scale()
        K = self.degree + 1
        S = np.zeros((K, K))
        for k in range(K):
            for j in range(k + 1):
                S[j, k] = math.comb(k, j) * (-m) ** (k - j) / h ** k
        return S

    def monomial_matrix(self) -> np.ndarray:
        """M = S P with (coefficients of x^j) = M c."""
        return self.shift_matrix() @ self.scaled_power_matrix()

    def monomial_error_bound(self, c: np.ndarray, Aw: np.ndarray,
                             rw: np.ndarray) -> np.ndarray:
        """Bound on |fl(M c) − M c*| per monomial coefficient, c* the exact least-squares
        Chebyshev coefficients, for M c formed in double precision (u = ε/2):

        - the conversion: S, P, their product and M c each carry rounding errors bounded
          componentwise by γ_n |S||P||c| with γ_n = n u/(1 − n u), n = 3K + 6 (Higham,
          Accuracy and Stability of Numerical Algorithms, 2002, (3.11)–(3.13)), which also
          covers the rounding of c itself;
        - the solution: the first-order forward error of the column-scaled least-squares
          solution c̃ = D c, ‖δc̃‖ ≤ u κ (1 + κ ‖r‖/(σ_max ‖c̃‖)) ‖c̃‖ (Golub & Van Loan,
          Matrix Computations, Thm 5.3.1, perturbations of relative size u in A and y), κ the
          condition of the column-scaled whitened design Aw and r the whitened residuals rw,
          taken through |M| as |M| D⁻¹ ‖δc̃‖.
        """
        K = self.degree + 1
        u = EPS / 2
        gamma = (3 * K + 6) * u / (1 - (3 * K + 6) * u)
        S, P = self.shift_matrix(), self.scaled_power_matrix()
        conversion = gamma * (np.abs(S) @ (np.abs(P) @ np.abs(c)))
        norms = np.sqrt(np.einsum("ij,ij->j", Aw, Aw))
        sv = np.linalg.svd(Aw / norms, compute_uv=False)
        kappa = sv[0] / sv[-1]
        ct = float(np.linalg.norm(c * norms))
        if ct == 0:
            return conversion
        dct = u * kappa * (1 + kappa * float(np.linalg.norm(rw)) / (sv[0] * ct)) * ct
        return conversion + np.abs(S @ P) @ (dct / norms)

    def raw_power_design(self, x: np.ndarray) -> np.ndarray:
        with np.errstate(over="ignore", invalid="ignore"):
            return np.vander(x, self.degree + 1, increasing=True)


class FourierBasis:
    """y = [a0] + Σ_j a_j cos(ω_j (x − x_o)) + b_j sin(ω_j (x − x_o))."""

    kind = "fourier"

    def __init__(self, frequencies: Sequence[float] | None = None,
                 angular_frequencies: Sequence[float] | None = None, *,
                 constant: bool = True, origin: float = 0.0) -> None:
        if (frequencies is None) == (angular_frequencies is None):
            raise InvalidInput("give frequencies (cycles per unit of x) or angular_frequencies "
                               "(radians per unit of x), exactly one", path=("basis",))
        field = "frequencies" if frequencies is not None else "angular_frequencies"
        values = as_vector(frequencies if frequencies is not None else angular_frequencies,
                           None, ("basis", field), field)
        self.field = field
        self.given = values
        self.omega = 2 * np.pi * values if frequencies is not None else values.copy()
        self.constant = bool(constant)
        self.origin = float(origin)
        m = values.size
        pairs = [[f"a{j + 1}", f"b{j + 1}"] for j in range(m)]
        unit = "" if frequencies is not None else " rad"
        zero = np.flatnonzero(self.omega == 0)
        if zero.size:
            j = int(zero[0])
            raise RankDeficient(f"the basis is rank deficient: {field}[{j}] is 0, whose sine "
                                f"is identically 0 (b{j + 1} is undetermined) and whose cosine "
                                "is the constant; leave it out (use constant)",
                                path=("basis", field, j), null_space=[{f"b{j + 1}": 1.0}])
        _duplicates(np.abs(self.omega), values, "the frequency" if frequencies is not None
                    else "the angular frequency", unit, pairs, ("basis", field))

    def prepare(self, x: np.ndarray) -> None:
        pass

    @property
    def names(self) -> list[str]:
        out = ["a0"] if self.constant else []
        for j in range(self.omega.size):
            out += [f"a{j + 1}", f"b{j + 1}"]
        return out

    def design(self, x: np.ndarray) -> np.ndarray:
        arg = np.outer(x - self.origin, self.omega)
        cols = np.empty((x.size, 2 * self.omega.size))
        cols[:, 0::2] = np.cos(arg)
        cols[:, 1::2] = np.sin(arg)
        return np.c_[np.ones(x.size), cols] if self.constant else cols

    def description(self) -> str:
        terms = ", ".join(f"ω{j + 1} = {w:.12g}" for j, w in enumerate(self.omega))
        const = "a0 + " if self.constant else ""
        return (f"y(x) = {const}Σ_j a_j cos(ω_j (x − x_o)) + b_j sin(ω_j (x − x_o)) with the "
                f"angular frequencies (radians per unit of x; ω = 2π·frequency) {terms} and "
                f"the origin x_o = {self.origin:.12g}; order [{', '.join(self.names)}]")


class ExponentialBasis:
    """y = [c] + Σ_j a_j exp(r_j (x − x_o))."""

    kind = "exponential"

    def __init__(self, rates: Sequence[float], *, constant: bool = False,
                 origin: float = 0.0) -> None:
        self.rates = as_vector(rates, None, ("basis", "rates"), "rates")
        self.constant = bool(constant)
        self.origin = float(origin)
        names = [[f"a{j + 1}"] for j in range(self.rates.size)]
        if self.constant:
            zero = np.flatnonzero(self.rates == 0)
            if zero.size:
                j = int(zero[0])
                raise RankDeficient(f"the basis is rank deficient: rates[{j}] is 0, so "
                                    f"exp(0·x) repeats the constant (c − a{j + 1} is "
                                    "undetermined); leave out one of them",
                                    path=("basis", "rates", j),
                                    null_space=[{"c": 1.0, f"a{j + 1}": -1.0}])
        _duplicates(self.rates, self.rates, "the rate", "", names, ("basis", "rates"))

    def prepare(self, x: np.ndarray) -> None:
        pass

    @property
    def names(self) -> list[str]:
        return (["c"] if self.constant else []) + [f"a{j + 1}" for j in range(self.rates.size)]

    def design(self, x: np.ndarray) -> np.ndarray:
        with np.errstate(over="ignore"):
            E = np.exp(np.outer(x - self.origin, self.rates))
        if not np.all(np.isfinite(E)) or np.max(np.abs(E), initial=0.0) > 1e300:
            raise InvalidInput("exp(rate·(x − origin)) overflows for these x; set the basis "
                               "origin inside the range of x", path=("basis", "origin"))
        return np.c_[np.ones(x.size), E] if self.constant else E

    def description(self) -> str:
        terms = ", ".join(f"r{j + 1} = {r:.12g}" for j, r in enumerate(self.rates))
        const = "c + " if self.constant else ""
        return (f"y(x) = {const}Σ_j a_j exp(r_j (x − x_o)) with the rates {terms} and the "
                f"origin x_o = {self.origin:.12g} (Horn 2.5: bases s_j = exp(r_j)); order "
                f"[{', '.join(self.names)}]")


Basis = PolynomialBasis | FourierBasis | ExponentialBasis


def _condition(A: np.ndarray) -> float | None:
    """Condition number of a column-scaled matrix (None if not finite)."""
    if not np.all(np.isfinite(A)):
        return None
    norms = np.sqrt(np.einsum("ij,ij->j", A, A))
    if np.any(norms == 0):
        return None
    s = np.linalg.svd(A / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else None


def explain_rank_deficiency(exc: RankDeficient, basis: Basis) -> RankDeficient:
    """``exc`` (from the linear model of ``basis``) with the undetermined basis functions
    named (Fourier: cos/sin and ω; exponential: the rate)."""
    names = set()
    for combo in exc.extra.get("null_space", []):
        names |= set(combo)
    meaning = []
    if isinstance(basis, FourierBasis):
        for nm in sorted(names):
            if nm == "a0":
                meaning.append("a0 = the constant")
            else:
                j = int(nm[1:]) - 1
                fn = "cos" if nm[0] == "a" else "sin"
                meaning.append(f"{nm} = {fn} at ω = {basis.omega[j]:.12g}")
    elif isinstance(basis, ExponentialBasis):
        for nm in sorted(names):
            meaning.append("c = the constant" if nm == "c" else
                           f"{nm} = exp at rate {basis.rates[int(nm[1:]) - 1]:.12g}")
    suffix = f" ({'; '.join(meaning)})" if meaning else ""
    return RankDeficient("the basis functions are linearly dependent on the given x: "
                         + exc.detail + suffix, path=("basis",), **exc.extra)


def basis_design(basis: Basis, x: np.ndarray, where: str = "given") -> np.ndarray:
    """A = ``basis.design(x)`` after ``basis.prepare(x)``. A polynomial or Fourier basis
    function (|f| ≤ 1 on the data) that vanishes at every x raises ``RankDeficient``: its
    column of rounding noise (sin(πk) at integers k) would pass a column-scaled rank test.
    ``where`` names the abscissae in the message (given, planned)."""
    basis.prepare(x)
    A = basis.design(x)
    names = basis.names
    if not isinstance(basis, ExponentialBasis):
        dead = np.flatnonzero(np.max(np.abs(A), axis=0) <= 1e-9)
        if dead.size:
            k = int(dead[0])
            what = names[k] + (f" (the {'cosine' if names[k][0] == 'a' else 'sine'} at ω = "
                               f"{basis.omega[int(names[k][1:]) - 1]:.12g}, e.g. a sine at "
                               "the Nyquist frequency of a uniform grid)"
                               if isinstance(basis, FourierBasis) else "")
            raise RankDeficient(f"the basis is rank deficient: the basis function of {what} "
                                f"vanishes at every {where} x, so its coefficient is "
                                "undetermined", path=("basis",), null_space=[{names[k]: 1.0}])
    return A


def fit_basis(x, y, basis: Basis, *, covariance: ObservationCovariance | None = None,
              sigma: float | None = None,
              predict_at: Sequence[float] | None = None,
              new_observation_sigma: float | None = None, confidence: float = 0.95,
              options: TestOptions | None = None,
              parameters_of_interest: Sequence[str | int] | None = None,
              groups: Groups | None = None,
              priors: ParameterPrior | None = None) -> EstimationResult:
    """Estimate the coefficients of ``basis`` from observations y(x) with ``covariance``;
    ``geometry.prediction`` has the fitted function at ``predict_at`` with its theoretical
    and empirical standard deviations and bands at ``confidence`` (and, when
    ``new_observation_sigma`` is given, the same for a new observation there). ``groups``:
    the observation groups (default one per y); ``priors``: a prior on some coefficients, one
    more group after the data (``engine.priors``)."""
    xv = as_vector(x, None, ("x",), "x")
    yv = as_vector(y, xv.size, ("y",), "y")
    covariance = covariance_or_sigma(covariance, sigma, xv.size)   # σ for every y, if given
    if not 0 < confidence < 1:
        raise InvalidInput(f"confidence must lie in (0, 1), got {confidence}",
                           path=("confidence",))
    A = basis_design(basis, xv)
    names = basis.names
    try:
        result = adjust_linear(A, yv, covariance=covariance, groups=groups,
                               parameter_names=names, priors=priors,
                               parameters_of_interest=parameters_of_interest, options=options)
    except RankDeficient as exc:
        raise explain_rank_deficiency(exc, basis) from None
    cov = covariance or ObservationCovariance.identity(xv.size)
    cond = _condition(cov.whiten(A))
    extra: dict = {"condition_number": cond}
    k = len(names)
    blocks = [GeometryBlock("coefficients", [("coefficients", k)],
                            result.values.copy(), np.eye(k), basis.description(),
                            extra=extra)]
    if isinstance(basis, PolynomialBasis):
        raw = basis.raw_power_design(xv)
        with np.errstate(all="ignore"):
            raw_cond = _condition(cov.whiten(raw)) if np.all(np.isfinite(raw)) else None
        if raw_cond is not None and not np.isfinite(raw_cond):
            raw_cond = None                                      # overflow: reported as ∞
        extra["raw_power_condition_number"] = raw_cond
        extra["condition_note"] = (
            "condition numbers of the column-scaled whitened design: condition_number for the "
            "Chebyshev basis used here (solved by QR), raw_power_condition_number for the "
            "powers x^j of Horn 2.4; normal equations square them")
        P = basis.scaled_power_matrix()
        m, h = basis._scale()
        blocks.append(GeometryBlock(
            "scaled_power", [("coefficients", len(names))], P @ result.values, P,
            f"coefficients p_j of y = Σ_j p_j t^j in the scaled variable t = (x − {m:.12g})/"
            f"{h:.12g} (well conditioned); order [p0, …, p{basis.degree}]"))
        M = basis.monomial_matrix()
        with np.errstate(all="ignore"):
            mono = M @ result.values
            bound = basis.monomial_error_bound(result.values, cov.whiten(A),
                                               cov.whiten(result.residuals))
            relative = bound / np.abs(mono)
            # their covariances M Σ Mᵀ (and its empirical multiple) must be finite too: raw
            # powers of tiny |x| have huge coefficients whose variances overflow
            mono_cov = M @ result.covariance_theoretical @ M.T
            vf = result.variance_factor.estimate if result.covariance_empirical is not None \
                else 1.0
            spread = np.abs(np.diag(mono_cov)) * max(float(vf), 1.0)
        finite = bool(np.all(np.isfinite(mono)) and np.all(np.isfinite(bound))
                      and np.all(np.isfinite(mono_cov)) and np.all(np.isfinite(spread)))
        worst = int(np.argmax(np.where(np.isnan(relative), np.inf, relative))) if finite else 0
        digits = float(-np.log10(relative[worst])) if finite and relative[worst] > 0 \
            else (16.0 if finite else 0.0)
        # a condition number near 1/ε is itself known only to about its order of magnitude
        raw = ("∞" if raw_cond is None else f"{raw_cond:.3g}"
               if raw_cond * np.finfo(float).eps < 1e-3 else f"of order 1e{np.log10(raw_cond):.0f}")
        if finite and digits >= MONOMIAL_DIGITS:
            # evaluating Σ m_j x^j in double precision: rounding ≈ u Σ_j |m_j| |x|^j
            with np.errstate(all="ignore"):
                terms = np.abs(basis.raw_power_design(xv)) @ np.abs(mono)
                lost = float(np.log10(max(np.max(terms) / max(np.max(np.abs(result.fitted)),
                                                                1e-300), 1.0)))
            blocks.append(GeometryBlock(
                "monomial", [("coefficients", len(names))], mono, M,
                f"coefficients m_j of y = Σ_j m_j x^j (raw powers of x, the form of numpy."
                f"polynomial.polynomial.polyfit); order [m0, …, m{basis.degree}]",
                extra={"error_bound": bound, "correct_digits": digits,
                       "evaluation_digits_lost": lost, "note": (
                    f"converted from the Chebyshev coefficients in double precision; "
                    f"error_bound bounds each coefficient's error from rounding (conversion "
                    f"and least-squares solution), so every coefficient has at least "
                    f"{digits:.1f} correct significant digits (m{worst} is the least "
                    f"accurate). The raw-power design has condition {raw}: do not fit with "
                    f"raw powers, and evaluating Σ m_j x^j in double precision on the data "
                    f"range loses up to {lost:.1f} of the 16 digits to cancellation (the "
                    "Chebyshev form is evaluated stably)")}))
        else:
            extra["monomial"] = (
                "the coefficients of the raw powers x^j are not reported: converting the "
                "Chebyshev coefficients to them in double precision can err by up to "
                + (f"{bound[worst]:.3g} in m{worst} (relative error bound "
                   f"{relative[worst]:.3g}: {max(digits, 0.0):.1f} correct digits guaranteed, "
                   f"fewer than {MONOMIAL_DIGITS:.0f})" if finite
                   else "an unknown amount (their values, error bounds or covariances overflow "
                         "double precision)")
                + f"; the raw-power design has condition {raw}. Use the Chebyshev or "
                "scaled-power form")
    elif isinstance(basis, FourierBasis):
        blocks += _amplitude_phase(basis, result.values)
    result.geometry = BasisGeometry(
        blocks=present(blocks, result), parameter_representation=basis.description(),
        basis=basis.kind,
        prediction=None if predict_at is None else predict(
            basis, result, predict_at, new_observation_sigma, confidence))
    return result


class BasisProblem(LinearProblem):
    """A basis fit as an ``engine.problem.Problem``: the linear problem E(y) = A(x) c with
    every y_i one group (``LinearProblem``: its tests of removed groups, Monte Carlo samples
    and priors), each estimate by ``fit_basis`` (its geometry and predictions). The polynomial
    domain is that of all x, so that re-estimates from a subset keep the coefficients'
    meaning."""

    def __init__(self, x, y, basis: Basis, *, covariance: ObservationCovariance | None = None,
                 predict_at: Sequence[float] | None = None,
                 new_observation_sigma: float | None = None, confidence: float = 0.95,
                 options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 priors: ParameterPrior | None = None) -> None:
        self.x = as_vector(x, None, ("x",), "x")
        yv = as_vector(y, self.x.size, ("y",), "y")
        if not 0 < confidence < 1:
            raise InvalidInput(f"confidence must lie in (0, 1), got {confidence}",
                               path=("confidence",))
        self.basis = basis
        super().__init__(basis_design(basis, self.x), yv, covariance=covariance,
                         parameter_names=basis.names, options=options,
                         parameters_of_interest=parameters_of_interest, priors=priors)
        self.fit = {"predict_at": predict_at, "new_observation_sigma": new_observation_sigma,
                    "confidence": confidence, "options": options,
                    "parameters_of_interest": parameters_of_interest}

    def _estimate(self, cov, groups, obs):
        cov, groups, obs, prior = split_prior(self, cov, groups, obs)
        sl = slice(None) if obs is None else obs
        return fit_basis(self.x[sl], self.l[sl], self.basis, covariance=cov, groups=groups,
                         priors=prior, **self.fit)


def _amplitude_phase(basis: FourierBasis, c: np.ndarray) -> list[GeometryBlock]:
    """a cos ωx + b sin ωx = A cos(ωx − φ), A = √(a² + b²), φ = atan2(b, a)."""
    k0 = 1 if basis.constant else 0
    m = basis.omega.size
    a, b = c[k0::2][:m], c[k0 + 1::2][:m]
    amp = np.hypot(a, b)
    if not np.all(amp > 0):
        return []
    J = np.zeros((2 * m, c.size))
    for j in range(m):
        ia, ib = k0 + 2 * j, k0 + 2 * j + 1
        J[j, ia], J[j, ib] = a[j] / amp[j], b[j] / amp[j]
        J[m + j, ia], J[m + j, ib] = -b[j] / amp[j] ** 2, a[j] / amp[j] ** 2
    return [GeometryBlock(
        "amplitude_phase", [("amplitude", m), ("phase", m)], np.r_[amp, np.arctan2(b, a)], J,
        "per frequency j: a_j cos(ω_j (x − x_o)) + b_j sin(ω_j (x − x_o)) = A_j cos(ω_j (x − "
        "x_o) − φ_j) with amplitude A_j = √(a_j² + b_j²) and phase φ_j = atan2(b_j, a_j) "
        "(radians); order [A_1, …, A_m, φ_1, …, φ_m] (first order: valid while A_j ≫ its "
        "standard deviation)")]


def predict(basis: Basis, result: EstimationResult, predict_at: Sequence[float],
            new_observation_sigma: float | None, confidence: float) -> dict:
    """ŷ(x) = a(x)ᵀ ĉ with σ² = a(x)ᵀ Σ_ĉĉ a(x) (confidence band of the function) and, for a
    new observation with standard deviation σ_new, σ² + σ_new² (prediction band). The
    theoretical band uses the normal quantile, the empirical one σ̂0 and Student's t with the
    redundancy as degrees of freedom."""
    xp = as_vector(predict_at, None, ("predict_at",), "predict_at")
    with np.errstate(all="ignore"):
        Ap = basis.design(xp)
        value = Ap @ result.values
        var = np.einsum("ij,jk,ik->i", Ap, result.covariance_theoretical, Ap)
    var = np.clip(var, 0.0, None)
    s0sq = result.variance_factor.estimate
    R = result.variance_factor.redundancy
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    tq = float(stats.t.ppf(0.5 + confidence / 2, R)) if R > 0 else None

    def band(v: np.ndarray) -> dict:
        with np.errstate(all="ignore"):
            sd = np.sqrt(v)
            out = {"std": sd, "lower": value - z * sd, "upper": value + z * sd,
                   "std_empirical": None, "lower_empirical": None, "upper_empirical": None}
            if s0sq is not None:
                sde = np.sqrt(s0sq * v)
                out.update(std_empirical=sde, lower_empirical=value - tq * sde,
                           upper_empirical=value + tq * sde)
        return out

    out = {"x": xp, "value": value, "confidence": confidence, "function": band(var),
           "normal_quantile": z, "t_quantile": tq, "degrees_of_freedom": R}
    if new_observation_sigma is not None:
        if not np.isfinite(new_observation_sigma) or new_observation_sigma < 0:
            raise InvalidInput("new_observation_sigma must be a non-negative number",
                               path=("new_observation_sigma",))
        out["new_observation"] = {"observation_std": float(new_observation_sigma),
                                  **band(var + float(new_observation_sigma) ** 2)}
    else:
        out["new_observation"] = None
    _require_finite_prediction(xp, out)
    return out


def _require_finite_prediction(xp: np.ndarray, out: dict) -> None:
    """Refuse abscissae where the prediction, its standard deviations or bands overflow
    (a polynomial of degree k grows as |x|^k, its variance as |x|^2k): a 200 carries no null
    where a number is promised."""
    finite = np.isfinite(out["value"])
    for band in (out["function"], out["new_observation"] or {}):
        for v in band.values():
            if isinstance(v, np.ndarray):
                finite &= np.isfinite(v)
    bad = np.flatnonzero(~finite)
    if bad.size:
        i = int(bad[0])
        raise InvalidInput(
            f"predict_at[{i}] = {xp[i]:g} lies so far from the data that the fitted function, "
            "its standard deviation or its band there overflows double precision; predict "
            "nearer the data", path=("predict_at", i))
