"""Gauge freedom: S-transformations of covariance matrices, reduced coordinates and the
comparison of a covariance with a criterion matrix (Förstner ch. 15, corrected per the notes'
errata), plus the gauge change of a sparse solution through callables (no U×U matrix).

Conventions. U parameters, k gauge freedoms. ``H`` (U×k) spans the gauge freedoms (the null
space of the normal matrix of a free network): translations, rotations about the centroid and
scale of the approximate coordinates, centred and scaled for conditioning. ``weights`` w (U,)
in [0, 1] choose the datum: W = Diag(w) (Förstner (15.5)). S-transformations act on covariances
and on corrections (differentials) Δx, not on coordinates themselves (footnote of ch. 15):
comparing the coordinates of two estimates needs a K-transformation (a similarity fitted
between them) first.
"""

from .basis import FREEDOMS, GAUGE_TYPES, Gauge, check_basis, freedoms_of, gauge_basis
from .covariance import GaugeCovariance
from .criterion import Comparison, compare_covariances, criterion_matrix
from .transformation import STransform, reduced_basis, s_matrix, s_transform
from .validation import CONDITION_RTOL, GAUGE_RTOL, RANK_RTOL, square_covariance

__all__ = ["CONDITION_RTOL", "FREEDOMS", "GAUGE_RTOL", "GAUGE_TYPES", "RANK_RTOL", "Comparison",
           "Gauge", "GaugeCovariance", "STransform", "check_basis", "compare_covariances",
           "criterion_matrix", "freedoms_of", "gauge_basis", "reduced_basis", "s_matrix",
           "s_transform", "square_covariance"]
