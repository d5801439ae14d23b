"""The ``basis`` of ``/v1/fit/basis`` and ``/v1/design/basis`` requests as an engine basis,
and a ``/v1/fit/basis`` request as an engine ``Problem``."""

from __future__ import annotations

from engine.gauss_markov import as_vector
from engine.groups import Groups
from engine.models.basis import BasisProblem, ExponentialBasis, FourierBasis, PolynomialBasis
from schemas.basis import BasisRequest, PolynomialBasisSpec

from .. import convert


def basis_of(spec):
    """The engine's basis for a request's ``basis`` (polynomial, Fourier or exponential)."""
    if isinstance(spec, PolynomialBasisSpec):
        return PolynomialBasis(spec.degree)
    if spec.kind == "fourier":
        return FourierBasis(spec.frequencies, spec.angular_frequencies, constant=spec.constant,
                            origin=spec.origin)
    return ExponentialBasis(spec.rates, constant=spec.constant, origin=spec.origin)


def basis_problem(req: BasisRequest) -> BasisProblem:
    """A basis request as an engine problem (one group per observation y_i)."""
    basis = basis_of(req.basis)
    x = as_vector(req.x, None, ("x",), "x")
    n = x.size
    cov = convert.covariance(req.covariance, n, Groups(n))
    sigma_new = req.new_observation_sigma
    if sigma_new is None:
        sigma_new = 1.0 if req.covariance is None else req.covariance.sigma
    return BasisProblem(x, req.y, basis, covariance=cov, predict_at=req.predict_at,
                        new_observation_sigma=sigma_new, confidence=req.confidence,
                        options=convert.options(req.options),
                        parameters_of_interest=req.parameters_of_interest,
                        priors=convert.prior(req.priors))
