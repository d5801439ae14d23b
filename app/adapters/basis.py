"""The ``basis`` of ``/v1/fit/basis`` and ``/v1/design/basis`` requests as an engine basis."""

from __future__ import annotations

from engine.models.basis import ExponentialBasis, FourierBasis, PolynomialBasis
from schemas.basis import PolynomialBasisSpec


def basis_of(spec):
    """The engine's basis for a request's ``basis`` (polynomial, Fourier or exponential)."""
    if isinstance(spec, PolynomialBasisSpec):
        return PolynomialBasis(spec.degree)
    if spec.kind == "fourier":
        return FourierBasis(spec.frequencies, spec.angular_frequencies, constant=spec.constant,
                            origin=spec.origin)
    return ExponentialBasis(spec.rates, constant=spec.constant, origin=spec.origin)
