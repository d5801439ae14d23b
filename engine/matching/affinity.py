"""Local affinity of a homography, its decomposition and its approximation quality over a
window (Förstner ch. 31, corrected per the notes).

y = H x (homogeneous), H = [[A_H, t], [pᵀ, s]]. At the point x, with y = H [x; 1] = [y0; y_h]
and y = y0 / y_h, the Jacobian is A = ∂y/∂x = (y_h A_H − y0 pᵀ) / y_h² (31.6) = (A_H − y pᵀ)/y_h
(31.9); the local affine map is x' ↦ A x' + a with a = y − A x, parameters column-wise
[a11, a21, a12, a22, a1, a2] (Förstner (26.2) order).

Decomposition (31.16)–(31.33) for det A > 0: scale √det A (= e^{p1}); rotation from the SVD,
R = U Vᵀ (31.21), whose angle is atan2(a21 − a12, a11 + a22) (the closest rotation); from the
QR decomposition A = R S with S upper triangular and positive diagonal (31.17), atan2(a21, a11);
from A = S R with S lower triangular (QR of Aᵀ, (31.19)), atan2(−a12, a11); and the exponential
form A = exp(Σ pᵢ Bᵢ) with B1 = I, B2 = [[0, −1], [1, 0]], B3 = [[0, 1], [1, 0]],
B4 = Diag(1, −1) (31.22)–(31.26): p = (½(B11 + B22), ½(B21 − B12), ½(B12 + B21),
½(B11 − B22)) of B = log A; e^{p1} is the scale (the notes' "log p1" is wrong), p2 the rotation
(31.32), p3, p4 the shears, d_s = |[p3, p4]| (31.33). Corrected: cond(A) ≈ e^{2 d_s}, not
d_s² (31.34); exp of a symmetric shear is [[cosh p, sinh p], [sinh p, cosh p]], not the
e^{±p/2} sums of (31.29)/(31.30). A is treated as a scaled rotation when cond(A) ≤ 1.5
(ch. 31.6).

Approximation over a window (not in Förstner's notes; exact): for an offset d from x,
y(x + d) − y(x) − A d = −A d · ε/(1 + ε) with ε = pᵀd / y_h, so over the square |dᵢ| ≤ w the
relative error is at most ρ/(1 − ρ), ρ = w (|p1| + |p2|)/|y_h|.

Covariances: of vec(H) row-major (9×9) or of its first eight entries (8×8, H33 fixed),
propagated to first order with the analytic Jacobians; the log-parameter Jacobian inverts the
Fréchet derivative of expm."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import linalg, optimize, stats

from engine.errors import DegenerateConfiguration, InvalidInput, Path
from engine.propagation.common import covariance_matrix, finite_array

AFFINE_NAMES = ("a11", "a21", "a12", "a22", "a1", "a2")
DECOMPOSITION_NAMES = ("scale", "rotation_svd", "rotation_qr", "rotation_qr_transposed",
                       "p1", "p2", "p3", "p4")
SIMILARITY_CONDITION = 1.5        # ch. 31.6: threshold for an approximate scaled rotation
MAX_POINTS = 1000
_P = np.array([[0.5, 0.0, 0.0, 0.5], [0.0, 0.5, -0.5, 0.0], [0.0, 0.5, 0.5, 0.0],
               [0.5, 0.0, 0.0, -0.5]])          # vec_col(B) → p


def homography_matrix(value: Any, path: Path = ("homography",)) -> np.ndarray:
    H = finite_array(value, path, "homography", (3, 3))
    scale = float(np.abs(H).max())
    if scale == 0.0 or abs(np.linalg.det(H / scale)) < 1e-12:
        raise DegenerateConfiguration("the homography is singular (det H ≈ 0): it does not "
                                      "map the plane one-to-one", path=path)
    return H


def affinity_at(H: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
    """y(x), A = ∂y/∂x = (A_H − y pᵀ)/y_h (31.9) and y_h, at one point x (2: y 2, A 2×2, y_h a
    float) or vectorised over points (n×2: y n×2, A n×2×2, y_h n). The one implementation of
    the local affinity of a homography (also the rotation-only relative pose, H = R)."""
    x = np.asarray(x, dtype=float)
    X = x.reshape(-1, 2)
    q = X @ H[:, :2].T + H[:, 2]
    yh = q[:, 2]
    y = q[:, :2] / yh[:, None]
    A = (H[None, :2, :2] - y[:, :, None] * H[None, 2:3, :2]) / yh[:, None, None]
    if x.ndim == 1:
        return y[0], A[0], float(yh[0])
    return y, A, yh


def affinity_dx(H: np.ndarray, A: np.ndarray, yh: np.ndarray) -> np.ndarray:
    """∂A_ij/∂x_k = −(A_ik p_j + A_ij p_k)/y_h (n×2×2×2, indices i, j, k) from the vectorised
    ``affinity_at``; p = H[2, :2]."""
    p = H[2, :2]
    return -(np.einsum("nik,j->nijk", A, p) + np.einsum("nij,k->nijk", A, p)) \
        / yh[:, None, None, None]


def affinity_jacobian(H: np.ndarray, x: np.ndarray) -> np.ndarray:
    """∂[a11, a21, a12, a22, a1, a2]/∂vec(H) (row-major vec), 6 × 9, with a = y − A x."""
    xb = np.array([x[0], x[1], 1.0])
    y, A, yh = affinity_at(H, x)
    J = np.zeros((6, 9))
    for k in range(9):
        dH = np.zeros(9)
        dH[k] = 1.0
        dH = dH.reshape(3, 3)
        dyh = dH[2] @ xb
        dy = (dH[:2] @ xb - y * dyh) / yh
        dA = (dH[:2, :2] - np.outer(dy, H[2, :2]) - np.outer(y, dH[2, :2])) / yh - A * dyh / yh
        J[:4, k] = dA.ravel(order="F")
        J[4:, k] = dy - dA @ x
    return J


def log_affinity(A: np.ndarray, path: Path = ("affinity",)) -> np.ndarray:
    """The real principal matrix logarithm of a 2×2 A with det A > 0, in closed form:
    A = s (cosh μ I + sinh μ/μ M) with s = √det A and M traceless, M² = μ² I, so
    log A = ln s · I + M; μ = arccosh k (k = tr A/(2s) > 1) or i·arccos k (|k| < 1). For
    k ≤ −1 (negative real eigenvalues, e.g. a rotation by π) no real logarithm exists."""
    s = float(np.sqrt(np.linalg.det(A)))
    k = 0.5 * float(np.trace(A)) / s
    if not k > -1.0 + 1e-12:
        raise DegenerateConfiguration("the local affinity has negative real eigenvalues (e.g. "
                                      "a rotation by π): its real matrix logarithm, and hence "
                                      "the exponential decomposition, does not exist; use "
                                      "decompose = false", path=path)
    N = A / s - k * np.eye(2)
    if abs(k - 1.0) < 1e-8:
        ratio = 1.0 - (k - 1.0) / 3.0
    elif k > 1.0:
        mu = np.arccosh(k)
        ratio = mu / np.sinh(mu)
    else:
        theta = np.arccos(k)
        ratio = theta / np.sin(theta)
    return np.log(s) * np.eye(2) + ratio * N


def decompose(A: np.ndarray, path: Path = ("affinity",),
              threshold: float = SIMILARITY_CONDITION) -> dict[str, Any]:
    """Scale, the four rotation angles, the log parameters, shear measure, singular values and
    condition number of a 2×2 affinity with det A > 0."""
    det = float(np.linalg.det(A))
    if not det > 0.0:
        raise DegenerateConfiguration(f"the local affinity has det A = {det:.6g} ≤ 0 (it "
                                      "mirrors or collapses the plane): scale, rotation and "
                                      "shears are not defined; use decompose = false",
                                      path=path)
    B = log_affinity(A, path)
    p = _P @ B.ravel(order="F")
    sv = np.linalg.svd(A, compute_uv=False)
    cond = float(sv[0] / sv[1])
    a11, a21, a12, a22 = A.ravel(order="F")
    values = np.array([np.sqrt(det), np.arctan2(a21 - a12, a11 + a22), np.arctan2(a21, a11),
                       np.arctan2(-a12, a11), *p])
    return {"values": values, "B": B, "singular_values": sv, "condition_number": cond,
            "d_s": float(np.hypot(p[2], p[3])),
            "is_similarity": bool(cond <= threshold * (1.0 + 1e-12))}


def decomposition_jacobian(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """∂(DECOMPOSITION_NAMES)/∂vec_col(A), 8 × 4."""
    a11, a21, a12, a22 = A.ravel(order="F")
    J = np.zeros((8, 4))
    J[0] = 0.5 * np.sqrt(np.linalg.det(A)) * np.linalg.inv(A).T.ravel(order="F")
    u, v = a21 - a12, a11 + a22
    J[1] = (v * np.array([0.0, 1.0, -1.0, 0.0]) - u * np.array([1.0, 0.0, 0.0, 1.0])) / (
        u * u + v * v)
    J[2] = np.array([-a21, a11, 0.0, 0.0]) / (a11 * a11 + a21 * a21)
    J[3] = np.array([a12, 0.0, -a11, 0.0]) / (a11 * a11 + a12 * a12)
    J_exp = np.zeros((4, 4))
    for k in range(4):
        E = np.zeros(4)
        E[k] = 1.0
        J_exp[:, k] = linalg.expm_frechet(B, E.reshape(2, 2, order="F"),
                                          compute_expm=False).ravel(order="F")
    J[4:] = _P @ np.linalg.inv(J_exp)
    return J


def window_error(H: np.ndarray, x: np.ndarray, half_width: float,
                 path: Path = ("window", "half_width")) -> dict[str, Any]:
    """Largest deviation of the homography from its local affinity over the square window
    |dᵢ| ≤ w around x (exact: the maximum lies on the boundary, searched along the four
    edges), the rigorous bound ‖A‖₂ √2 w ρ/(1 − ρ) and ρ, the largest |pᵀd / y_h|."""
    if not (np.isfinite(half_width) and half_width > 0):
        raise InvalidInput(f"half_width must be positive, got {half_width}", path=path)
    _, A, yh = affinity_at(H, x)
    p = H[2, :2]
    rho = float(half_width * (abs(p[0]) + abs(p[1])) / abs(yh))
    if not rho < 1.0:
        raise DegenerateConfiguration(f"the window reaches the line the homography maps to "
                                      f"infinity (ρ = {rho:.3g} ≥ 1): choose a smaller window",
                                      path=path)

    def error(d: np.ndarray) -> np.ndarray:
        eps = (p @ d) / yh
        return -(A @ d) * eps / (1.0 + eps)

    w = half_width
    edges = [(np.array([w, 0.0]), np.array([0.0, 1.0])), (np.array([-w, 0.0]),
                                                         np.array([0.0, 1.0])),
             (np.array([0.0, w]), np.array([1.0, 0.0])), (np.array([0.0, -w]),
                                                         np.array([1.0, 0.0]))]
    best, at = -1.0, np.zeros(2)
    grid = np.linspace(-w, w, 65)
    for base, direction in edges:
        norms = [np.linalg.norm(error(base + s * direction)) for s in grid]
        k = int(np.argmax(norms))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        res = optimize.minimize_scalar(lambda s, b=base, e=direction: -np.linalg.norm(
            error(b + s * e)), bounds=(lo, hi), method="bounded",
            options={"xatol": 1e-10 * w})
        for s in (grid[k], float(res.x)):
            n = float(np.linalg.norm(error(base + s * direction)))
            if n > best:
                best, at = n, base + s * direction
    corners = np.array([[w, w], [-w, w], [-w, -w], [w, -w]])
    return {"half_width": w, "max_error": best, "at_offset": at,
            "relative_perspective": rho,
            "bound": float(np.linalg.norm(A, 2) * np.sqrt(2.0) * w * rho / (1.0 - rho)),
            "corner_offsets": corners,
            "corner_errors": np.array([error(c) for c in corners])}


def local_affinity(homography: Any, points: Any, *, covariance: Any = None,
                   decompose_affinity: bool = True, window_half_width: float | None = None,
                   similarity_threshold: float = SIMILARITY_CONDITION) -> dict[str, Any]:
    """Per point: y, A, the affine 2×3 [A | a], the decomposition, optionally their
    covariances from Σ_H and the approximation error over a window."""
    H = homography_matrix(homography)
    P = finite_array(points, ("points",), "points", (None, 2))
    if not 1 <= len(P) <= MAX_POINTS:
        raise InvalidInput(f"give 1 to {MAX_POINTS} points, got {len(P)}", path=("points",))
    if not (np.isfinite(similarity_threshold) and similarity_threshold >= 1.0):
        raise InvalidInput("similarity_threshold is a condition number: ≥ 1",
                           path=("similarity_threshold",))
    S = None
    if covariance is not None:
        n = finite_array(covariance, ("covariance",), "covariance of vec(H)", (None, None)).shape[0]
        if n not in (8, 9):
            raise InvalidInput(f"the covariance of H must be 9×9 (row-major vec(H)) or 8×8 "
                               f"(H33 fixed), got {n} rows", path=("covariance",))
        S = covariance_matrix(covariance, n, ("covariance",), "covariance of vec(H)")
    scale = float(np.abs(H).max())        # A does not depend on the scale of H: normalise
    H = H / scale
    if S is not None:
        S = S / scale**2
    out = []
    for i, x in enumerate(P):
        where: Path = ("points", i)
        with np.errstate(all="ignore"):
            y, A, yh = affinity_at(H, x)
        if not (abs(yh) > 1e-12 * (1.0 + np.abs(x).sum()) and np.all(np.isfinite(A))
                and np.all(np.isfinite(y))):
            raise DegenerateConfiguration("the homography maps this point to infinity "
                                          "(y_h ≈ 0) or the point is too large: no local "
                                          "affinity", path=where)
        a = y - A @ x
        item: dict[str, Any] = {"point": x, "image": y, "A": A,
                                "affine": np.c_[A, a], "determinant": float(np.linalg.det(A))}
        J = None
        if S is not None:
            J = affinity_jacobian(H, x)[:, :S.shape[0]]
            C = J @ S @ J.T
            item["affine_covariance"] = 0.5 * (C + C.T)
            item["affine_std"] = np.sqrt(np.clip(np.diag(C), 0.0, None))
            item["affine_jacobian"] = J / scale      # with respect to the given H
        if decompose_affinity:
            dec = decompose(A, where, similarity_threshold)
            item["decomposition"] = dict(zip(DECOMPOSITION_NAMES, dec["values"], strict=True))
            item["decomposition"].update(
                singular_values=dec["singular_values"], condition_number=dec["condition_number"],
                d_s=dec["d_s"], is_similarity=dec["is_similarity"])
            if J is not None:
                Jd = decomposition_jacobian(A, dec["B"]) @ J[:4]
                Cd = Jd @ S @ Jd.T
                Cd = 0.5 * (Cd + Cd.T)
                item["decomposition_covariance"] = Cd
                item["decomposition_std"] = np.sqrt(np.clip(np.diag(Cd), 0.0, None))
                item["shear_test"] = _shear_test(dec["values"][6:8], Cd[6:8, 6:8])
        if window_half_width is not None:
            item["window"] = window_error(H, x, window_half_width)
        finite = [v for v in item.values() if isinstance(v, np.ndarray | float)]
        if not all(np.all(np.isfinite(v)) for v in finite):
            raise DegenerateConfiguration("the local affinity is not finite at this point",
                                          path=where)
        out.append(item)
    return {"points": out, "representation": REPRESENTATION}


def _shear_test(shear: np.ndarray, C: np.ndarray) -> dict[str, Any]:
    """H0: no shear (p3 = p4 = 0, A a scaled rotation): X = [p3, p4] Σ⁻¹ [p3, p4]ᵀ ~ χ²₂."""
    w, V = np.linalg.eigh(C)
    keep = w > 1e-10 * max(w[-1], 1e-300)
    dof = int(keep.sum())
    if dof == 0:
        return {"statistic": None, "degrees_of_freedom": 0, "p_value": None}
    z = V[:, keep].T @ shear
    X = float(np.sum(z * z / w[keep]))
    return {"statistic": X, "degrees_of_freedom": dof, "distribution": f"chi2({dof})",
            "p_value": float(stats.chi2.sf(X, dof))}


REPRESENTATION = (
    "Per point x: image y = H(x) (Euclidean), A = ∂y/∂x (2×2, Förstner (31.6)/(31.9)), affine = "
    "[A | a] with a = y − A x, so that x' ↦ A x' + a approximates H near x. affine_covariance: "
    "of [a11, a21, a12, a22, a1, a2] (column-wise) from the covariance of vec(H) (row-major; "
    "8×8: H33 fixed), first order. decomposition (det A > 0): scale √det A; rotations in "
    "radians from the SVD (U Vᵀ), from A = R·S (S upper triangular) and from A = S·R (S lower "
    "triangular); p1…p4 with A = exp(p1 I + p2 [[0,−1],[1,0]] + p3 [[0,1],[1,0]] + "
    "p4 Diag(1,−1)) (e^{p1} = scale, p2 = rotation, p3, p4 shears), d_s = |[p3, p4]|, "
    "condition number σ1/σ2 ≈ e^{2 d_s}; is_similarity: condition number ≤ threshold. "
    "shear_test: [p3, p4] Σ⁻¹ [p3, p4]ᵀ ~ χ²₂ under 'no shear'. window: the exact largest "
    "|y(x + d) − y(x) − A d| over |dᵢ| ≤ w and the bound ‖A‖₂ √2 w ρ/(1 − ρ).")
