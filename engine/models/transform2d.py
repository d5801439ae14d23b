"""Plane transformations from point pairs: rigid, similarity (Förstner ch. 6.4–6.5), affine and
homography (Förstner ch. 24, generalised from the minimal 4-pair case to a Gauss–Helmert fit).

Each pair (s_i, t_i) is one group with the two constraints T(x; s_i) − t_i = 0
(``transforms_common``). Parameters (report coordinates, in this order):

- rigid:      [angle, tx, ty]          t = R(angle) s + (tx, ty), angle in radians
- similarity: [a, b, c, d]              t = [a −b; b a] s + (c, d)        (6.62)
- affine:     [a11, a12, a21, a22, tx, ty]   t = A s + (tx, ty)
- homography: [h11 … h33] (row-major)   t̃ ≅ H s̃, ‖H‖_F = 1, det H > 0: the minimal
  representation of ch. 24 is the 8-dimensional tangent space of the unit sphere in R⁹.

Like every transformation here, the estimation runs in centred coordinates and reports the
parameters in the given ones (``transforms_common``). The homography is in addition
conditioned (Hartley: mean distance √2, for source and target separately, M₁ and M₂): the
ambient parameter is the unit vector h̄ of H̄ = M₂ H M₁⁻¹, where the normal equations are well
conditioned, while observations, residuals and diagnostics stay in the given units. The
reported h = N(K h̄), K = M₂⁻¹ ⊗ M₁ᵀ (row-major vec; Förstner's column-major M₁ᵀ ⊗ M₂⁻¹ of
Algorithm 4, step 5), gets its covariance through (I − h hᵀ) K J_⊥ / |K h̄| — the
renormalisation the notes (ch. 24 pitfalls) ask for. Start: the normalised DLT."""

from __future__ import annotations

import numpy as np

from ..errors import DegenerateConfiguration
from ..manifolds import ParameterSpace, UnitVector, tangent_basis
from .base import GeometryBlock
from .transforms_common import TransformModel, check_spread, procrustes, weighted_linear

DLT_RTOL = 1e-8


def rot2(phi: float) -> np.ndarray:
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s], [s, c]])


class Rigid2D(TransformModel):
    kind = "rigid"
    dim = 2
    min_pairs = 2
    parameter_names = ("angle", "tx", "ty")
    representation = ("rotation angle (radians, counter-clockwise) and translation (tx, ty) of "
                      "t = R(angle) s + (tx, ty); order [angle, tx, ty]")

    def initial(self, source, target, weights, alpha):
        check_spread(source, weights, 1, "source", self.kind,
                     "the rotation is undetermined", ("source",))
        R, _, t = procrustes(source, target, weights, scale=False, alpha=alpha)
        return np.array([np.arctan2(R[1, 0], R[0, 0]), *t])

    def apply(self, x, P):
        return P @ rot2(x[0]).T + x[1:3]

    def jacobian_x(self, x, P):
        c, s = np.cos(x[0]), np.sin(x[0])
        dR = np.array([[-s, -c], [c, -s]])
        J = np.zeros((len(P), 2, 3))
        J[:, :, 0] = P @ dR.T
        J[:, 0, 1] = J[:, 1, 2] = 1.0
        return J

    def jacobian_p(self, x, P):
        return np.broadcast_to(rot2(x[0]), (len(P), 2, 2))

    def report(self, x):
        """τ = τ' + m_t − R m_s."""
        return np.r_[x[0], x[1:3] + self.m_t - rot2(x[0]) @ self.m_s]

    def report_jacobian(self, x):
        c, s = np.cos(x[0]), np.sin(x[0])
        J = np.eye(3)
        J[1:, 0] = -np.array([[-s, -c], [c, -s]]) @ self.m_s
        return J

    def geometry(self, x, result):
        x = self.report(x)
        c, s = np.cos(x[0]), np.sin(x[0])
        angle = float(np.arctan2(s, c))
        J = np.array([[-s, 0, 0], [-c, 0, 0], [0, 1, 0], [c, 0, 0], [-s, 0, 0], [0, 0, 1]])
        return [
            GeometryBlock("rigid", [("angle", 1), ("translation", 2)],
                          np.array([angle, x[1], x[2]]), np.eye(3),
                          "rotation angle (radians, counter-clockwise, in (−π, π]) and "
                          "translation of t = R(angle) s + translation; covariance order "
                          "[angle, tx, ty]"),
            GeometryBlock("matrix", [("matrix", 6)],
                          np.array([c, -s, x[1], s, c, x[2]]), J,
                          "the 2×3 matrix [R | translation] row-major: [r11, r12, tx, r21, "
                          "r22, ty]"),
        ]


class Similarity2D(TransformModel):
    kind = "similarity"
    dim = 2
    min_pairs = 2
    parameter_names = ("a", "b", "c", "d")
    representation = ("similarity t = [a −b; b a] s + (c, d) of Förstner (6.62): a = λ cos φ, "
                      "b = λ sin φ (scale λ, angle φ), translation (c, d); order [a, b, c, d]")

    def initial(self, source, target, weights, alpha):
        check_spread(source, weights, 1, "source", self.kind,
                     "scale and rotation are undetermined", ("source",))
        check_spread(target, weights, 1, "target", self.kind,
                     "the scale is zero and the rotation undetermined", ("target",))
        R, lam, t = procrustes(source, target, weights, scale=True, alpha=alpha)
        return np.array([lam * R[0, 0], lam * R[1, 0], *t])

    def apply(self, x, P):
        a, b, c, d = x
        return np.c_[a * P[:, 0] - b * P[:, 1] + c, b * P[:, 0] + a * P[:, 1] + d]

    def jacobian_x(self, x, P):
        X, Y = P[:, 0], P[:, 1]
        one, zero = np.ones_like(X), np.zeros_like(X)
        return np.stack([np.c_[X, -Y, one, zero], np.c_[Y, X, zero, one]], axis=1)  # (6.64)

    def jacobian_p(self, x, P):
        a, b = x[0], x[1]
        return np.broadcast_to(np.array([[a, -b], [b, a]]), (len(P), 2, 2))

    def report_jacobian(self, x):
        mx, my = self.m_s
        return np.array([[1, 0, 0, 0], [0, 1, 0, 0], [-mx, my, 1, 0], [-my, -mx, 0, 1.0]])

    def report(self, x):
        """(c, d) = (c', d') + m_t − [a −b; b a] m_s: linear."""
        return self.report_jacobian(x) @ x + np.r_[0.0, 0.0, self.m_t]

    def geometry(self, x, result):
        x = self.report(x)
        a, b, c, d = x
        lam = float(np.hypot(a, b))
        J = np.array([[a / lam, b / lam, 0, 0], [-b / lam ** 2, a / lam ** 2, 0, 0],
                      [0, 0, 1, 0], [0, 0, 0, 1]])
        M = np.array([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0],
                      [0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=float)
        return [
            GeometryBlock("similarity", [("scale", 1), ("angle", 1), ("translation", 2)],
                          np.array([lam, np.arctan2(b, a), c, d]), J,
                          "scale λ = √(a² + b²), rotation angle φ = atan2(b, a) (radians, "
                          "counter-clockwise) and translation (c, d) of t = λ R(φ) s + (c, d);"
                          " covariance order [scale, angle, tx, ty]"),
            GeometryBlock("matrix", [("matrix", 6)], M @ x, M,
                          "the 2×3 matrix [λR | translation] row-major: [a, −b, c, b, a, d]"),
        ]


class Affine2D(TransformModel):
    kind = "affine"
    dim = 2
    min_pairs = 3
    parameter_names = ("a11", "a12", "a21", "a22", "tx", "ty")
    representation = ("affinity t = A s + (tx, ty), A = [a11 a12; a21 a22]; order [a11, a12, "
                      "a21, a22, tx, ty]")

    def initial(self, source, target, weights, alpha):
        check_spread(source, weights, 2, "source", self.kind,
                     "the affinity across the line is undetermined", ("source",))
        return weighted_linear(self.jacobian_x(None, source), target, weights)

    def apply(self, x, P):
        return P @ x[:4].reshape(2, 2).T + x[4:6]

    def jacobian_x(self, x, P):
        J = np.zeros((len(P), 2, 6))
        J[:, 0, 0:2] = P
        J[:, 1, 2:4] = P
        J[:, 0, 4] = J[:, 1, 5] = 1.0
        return J

    def jacobian_p(self, x, P):
        return np.broadcast_to(x[:4].reshape(2, 2), (len(P), 2, 2))

    def report_jacobian(self, x):
        J = np.eye(6)
        J[4:, :4] = -np.kron(np.eye(2), self.m_s)
        return J

    def report(self, x):
        """τ = τ' + m_t − A m_s: linear."""
        return self.report_jacobian(x) @ x + np.r_[np.zeros(4), self.m_t]

    def geometry(self, x, result):
        x = self.report(x)
        M = np.zeros((6, 6))
        for row, col in enumerate((0, 1, 4, 2, 3, 5)):
            M[row, col] = 1.0
        return [GeometryBlock("matrix", [("matrix", 6)], M @ x, M,
                              "the 2×3 matrix [A | translation] row-major: [a11, a12, tx, "
                              "a21, a22, ty]")]


# -- homography --------------------------------------------------------------------------------
def hartley(P: np.ndarray) -> np.ndarray:
    """Conditioning M (3×3): centroid to the origin, mean distance √2 (Hartley 1997)."""
    m = P.mean(axis=0)
    dist = np.mean(np.hypot(*(P - m).T))
    s = np.sqrt(2.0) / dist if dist > 0 else 1.0
    return np.array([[s, 0, -s * m[0]], [0, s, -s * m[1]], [0, 0, 1.0]])


def homogeneous(P: np.ndarray) -> np.ndarray:
    out = np.empty((len(P), P.shape[1] + 1))
    out[:, :-1] = P
    out[:, -1] = 1.0
    return out


def _project(W: np.ndarray) -> np.ndarray:
    return W[:, :2] / W[:, 2:3]


def _dproject(W: np.ndarray) -> np.ndarray:
    """∂(w₁/w₃, w₂/w₃)/∂w, (n, 2, 3)."""
    w3 = W[:, 2]
    J = np.zeros((len(W), 2, 3))
    J[:, 0, 0] = J[:, 1, 1] = 1.0 / w3
    J[:, :, 2] = -W[:, :2] / w3[:, None] ** 2
    return J


def dlt_rows(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Rows of the DLT t̃ × H s̃ = 0 (first two rows of the skew matrix, Förstner (24.10)–(24.12)),
    for row-major h: [s̃ᵀ, 0, −u s̃ᵀ], [0, s̃ᵀ, −v s̃ᵀ], (n, 2, 9)."""
    Ph = homogeneous(P)
    rows = np.zeros((len(P), 2, 9))
    rows[:, 0, :3] = rows[:, 1, 3:6] = Ph
    rows[:, 0, 6:] = -Q[:, :1] * Ph
    rows[:, 1, 6:] = -Q[:, 1:2] * Ph
    return rows


class Homography2D(TransformModel):
    """Ambient parameter: the unit vector h̄ of the conditioned homography H̄ = M₂ H M₁⁻¹ with
    the Hartley matrices M (centroid to the origin, mean distance √2), updated on the unit
    sphere (``UnitVector(9)``); the observations stay in the given units. Reported:
    h = N(K h̄), K = M₂⁻¹ ⊗ M₁ᵀ (row-major vec of M₂⁻¹ H̄ M₁), ∂h/∂δ = (I − h hᵀ) K J_⊥ / |K h̄|."""

    kind = "homography"
    dim = 2
    min_pairs = 4
    parameter_names = tuple(f"h{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3))
    representation = ("homography t̃ ≅ H s̃ (homogeneous, s̃ = [x, y, 1]), H as the unit vector "
                      "h = [h11, h12, h13, h21, …, h33] (row-major) with ‖H‖_F = 1 and "
                      "det H > 0; 8 degrees of freedom: the covariance (9×9) is of rank 8 with "
                      "null space h (tangent space of the unit sphere, Förstner ch. 24)")

    def __init__(self) -> None:
        super().__init__()
        self.s1 = self.s2 = 1.0
        self.dlt_condition = None
        self._at: tuple = (None, None)
        self._K_at: tuple = (None, None)

    def inner_space(self):
        return ParameterSpace([UnitVector(9)])

    def conditioning(self) -> tuple[np.ndarray, np.ndarray]:
        """M₁, M₂ in the given coordinates (the centroids are m_s, m_t)."""
        M1 = np.array([[self.s1, 0, -self.s1 * self.m_s[0]], [0, self.s1, -self.s1 * self.m_s[1]],
                       [0, 0, 1.0]])
        M2 = np.array([[self.s2, 0, -self.s2 * self.m_t[0]], [0, self.s2, -self.s2 * self.m_t[1]],
                       [0, 0, 1.0]])
        return M1, M2

    def _K(self) -> np.ndarray:
        """K = M₂⁻¹ ⊗ M₁ᵀ, kept for the last conditioning (read-only)."""
        key = (self.s1, self.s2, self.m_s.tobytes(), self.m_t.tobytes())
        cached_key, K = self._K_at
        if cached_key != key:
            M1, _ = self.conditioning()
            M2inv = np.array([[1 / self.s2, 0, self.m_t[0]], [0, 1 / self.s2, self.m_t[1]],
                              [0, 0, 1.0]])
            K = (M2inv[:, None, :, None] * M1.T[None, :, None, :]).reshape(9, 9)   # ⊗
            K.flags.writeable = False
            self._K_at = (key, K)
        return K

    def initial(self, source, target, weights, alpha):
        check_spread(source, weights, 2, "source", self.kind,
                     "the homography is undetermined", ("source",))
        check_spread(target, weights, 2, "target", self.kind,
                     "the homography would be singular", ("target",))
        self.s1 = np.sqrt(2.0) / np.mean(np.hypot(*source.T))      # centred: Hartley scale
        self.s2 = np.sqrt(2.0) / np.mean(np.hypot(*target.T))
        A = (np.sqrt(weights / weights.mean())[:, None, None]
             * dlt_rows(self.s1 * source, self.s2 * target)).reshape(-1, 9)
        _, sv, Vt = np.linalg.svd(A, full_matrices=A.shape[0] < 9)    # Vt: 9×9
        if sv[7] <= DLT_RTOL * sv[0]:
            raise DegenerateConfiguration(
                "the point pairs do not determine a homography (the DLT system has a "
                "null space of dimension > 1): three of four points are collinear, or the "
                "points are otherwise in a degenerate configuration", path=("source",))
        self.dlt_condition = float(sv[0] / sv[7])
        hb = Vt[-1]
        sv_h = np.linalg.svd(hb.reshape(3, 3), compute_uv=False)
        if sv_h[-1] <= DLT_RTOL * sv_h[0]:
            raise DegenerateConfiguration("the direct solution is a singular homography: the "
                                          "target points are degenerate", path=("target",))
        return hb if np.linalg.det(hb.reshape(3, 3)) > 0 else -hb

    def fit_fixed_source(self, source, target, target_blocks, start, **kwargs):
        """``homography_fit.fit_fixed_source``: the fixed-source Gauss–Helmert iteration with
        vectorised per-pair blocks."""
        from .homography_fit import fit_fixed_source
        return fit_fixed_source(self, source, target, target_blocks, start, **kwargs)

    def _W(self, x, P):
        """p̃ = [s₁ p, 1], w = H̄ p̃ and ∂π(w)/∂w per point, kept for the last (x, P) (the
        constraint and both Jacobians of one linearisation share them; read-only)."""
        key = (x.tobytes(), P.tobytes(), self.s1)
        cached_key, value = self._at
        if cached_key != key:
            Ph = homogeneous(self.s1 * P)
            W = Ph @ x.reshape(3, 3).T
            value = (Ph, W, _dproject(W))
            for a in value:
                a.flags.writeable = False
            self._at = (key, value)
        return value

    def apply(self, x, P):
        """t' = π(H̄ [s₁ s', 1]) / s₂ (centred coordinates)."""
        return _project(self._W(x, P)[1]) / self.s2

    def jacobian_x(self, x, P):
        """∂π(W)/∂W · ∂W/∂h: column 3j + k is ∂π/∂w_j · p̃_k (an outer product per point)."""
        Ph, _, D = self._W(x, P)
        n = len(Ph)
        return (D[:, :, :, None] * Ph[:, None, None, :]).reshape(n, 2, 9) / self.s2

    def jacobian_p(self, x, P):
        D = self._W(x, P)[2]
        return D @ x.reshape(3, 3)[:, :2] * (self.s1 / self.s2)

    def report(self, x):
        h = self._K() @ x
        return h / np.linalg.norm(h)

    def report_jacobian(self, x):
        K = self._K()
        h = K @ x
        n = np.linalg.norm(h)
        u = h / n
        return (np.eye(9) - np.outer(u, u)) @ K @ tangent_basis(x) / n

    def geometry(self, x, result):
        h = self.report(x)
        M1, M2 = self.conditioning()
        blocks = [GeometryBlock(
            "homography", [("matrix", 9)], h, np.eye(9),
            "H as the unit vector h (row-major, ‖H‖_F = 1, det H > 0); covariance 9×9 of rank "
            "8, null space h",
            extra={"conditioning": {"source": M1, "target": M2,
                                    "description": "Hartley conditioning matrices M₁ (source)"
                                    " and M₂ (target): the estimation ran on H̄ = M₂ H M₁⁻¹"},
                   "dlt_condition_number": self.dlt_condition})]
        if abs(h[8]) > 1e-12:
            J = np.eye(9) / h[8]
            J[:, 8] -= h / h[8] ** 2
            blocks.append(GeometryBlock(
                "homography_h33", [("matrix", 9)], h / h[8], J,
                "H scaled to h33 = 1 (row-major; h33 has zero variance), covariance propagated "
                "through the normalisation"))
        return blocks


MODELS = {"rigid": Rigid2D, "similarity": Similarity2D, "affine": Affine2D,
          "homography": Homography2D}


def model_for(kind: str) -> TransformModel:
    return MODELS[kind]()
