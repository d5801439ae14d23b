"""Sparse least squares for large networks: sparse LDLᵀ of the normal equations (qdldl, AMD),
the selected inverse by the Takahashi recurrences, and results without a dense covariance."""

from .assemble import SparseEstimate, assemble_sparse_result
from .factor import SparseNormalFactor, SparseProjector

__all__ = ["SparseEstimate", "SparseNormalFactor", "SparseProjector", "assemble_sparse_result"]
