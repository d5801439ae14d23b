"""The result of a solved sparse (linearised) Gauss–Markov problem without any dense
covariance: values, variances, the variance factor test and the self-diagnosis (the sparse
counterpart of ``engine.assemble.assemble_result``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..assemble import variance_factor
from ..covariance import ObservationCovariance
from ..diagnostics import diagnose_groups, summarize
from ..groups import Groups
from ..result import GroupDiagnostics, Summary, TestOptions, VarianceFactor
from ..stats import TestLevels
from .factor import SparseNormalFactor


@dataclass
class SparseEstimate:
    """Values with their theoretical (σ0² = 1) and empirical (σ̂0²-scaled, None without
    redundancy) variances, the variance factor, the per-group diagnostics and the summary.
    Covariance blocks come from ``covariance_blocks`` (via the factor's selected inverse)."""

    parameter_names: list[str]
    values: np.ndarray
    variances_theoretical: np.ndarray
    variances_empirical: np.ndarray | None
    variance_factor: VarianceFactor
    diagnostics: GroupDiagnostics
    summary: Summary
    parameters_of_interest: list[int] | None = None
    factor: SparseNormalFactor | None = field(default=None, repr=False, compare=False)

    def covariance_blocks(self, index_blocks: np.ndarray, empirical: bool = False
                          ) -> np.ndarray | None:
        """Blocks of Σ_x̂x̂ (B×d×d) for parameter index rows (B×d); empirical: σ̂0²-scaled
        (None without redundancy)."""
        C = self.factor.covariance_blocks(index_blocks)
        if not empirical:
            return C
        est = self.variance_factor.estimate
        return None if est is None else C * est


def assemble_sparse_result(*, names: list[str], values: np.ndarray,
                           factor: SparseNormalFactor, cov: ObservationCovariance,
                           groups: Groups, residual: np.ndarray, omega: float,
                           redundancy: int, options: TestOptions | None,
                           interest: list[int] | None) -> SparseEstimate:
    """As ``engine.assemble.assemble_result`` with ``residual`` v = fitted − observed and
    Ω = ṽᵀṽ, but no U×U covariance: variances from the selected inverse."""
    levels = TestLevels(options)
    vf = variance_factor(omega, redundancy, levels)
    diag = diagnose_groups(factor, cov, groups, residual, levels, interest)
    summary = summarize(diag, vf, interest is not None)
    var = factor.variances()
    return SparseEstimate(parameter_names=list(names), values=np.asarray(values, dtype=float),
                          variances_theoretical=var,
                          variances_empirical=None if vf.estimate is None else var * vf.estimate,
                          variance_factor=vf, diagnostics=diag, summary=summary,
                          parameters_of_interest=interest, factor=factor)
