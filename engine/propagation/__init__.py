"""First-order (and, for expressions, second-order) propagation of uncertainty through
geometric operations: motions (Förstner ch. 18), rotation parametrisations (ch. 35, 40, 41),
areas and volumes (ch. 25), the circularity test of four points (ch. 22), the inverse of an
uncertain matrix (ch. 14) and user expressions (ch. 12).

Every function takes values with a covariance and returns a ``Propagation``: the value, its
covariance, the Jacobian used and a sentence stating the representation (component order,
perturbation model), plus per-operation extras. Covariances are validated (size, finite,
symmetric, positive semi-definite) and errors carry the path of the offending field."""

from .common import Propagation

__all__ = ["Propagation"]
