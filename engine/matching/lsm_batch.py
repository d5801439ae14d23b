"""Least squares matching of many patch pairs at once (the keypoint list of
``/v1/match/points``): the computation of ``engine.matching.lsm.match``, vectorised over the
pairs.

The pairs of one size are stacked (P×H×W) and every step of the single-pair algorithm runs on
all of them at once: the NCC start (``ambiguity.scan`` on the stack), the coarse-to-fine
levels (the stack smoothed at once), the Gauss–Newton and estimating-equation iterations —
each pair start to end in one compiled pass (``lsm_kernels.iterate_stack``: normal
equations, rank and positive-definiteness tests, solve, update, stopping rule and overlap
freezing, the history in arrays) —, and the statistics (``lsm_kernels.statistics_stack``:
sandwich covariance with patch 2's noise propagated through each pair's interpolation
weights, effective redundancy, hat diagonal, condition; then the scalar self-diagnosis of
all pairs in arrays (``_Diagnoses``) and the shared ``summarize`` per pair). Python touches
a pair once per phase, to build its answer. A pair's answer is the one ``match`` gives, to
rounding.

Whatever is rare or not vectorised goes to ``match`` itself, pair by pair, so that the
answer (or the error) is exactly its: the symmetric mode, a noise to be estimated, a pair of
a size of its own, a pair whose iteration would raise, and any decision within a safety
margin of its threshold (rank, positive definiteness, the consistency checks). A converged
pair that fails (or nearly fails) a consistency check gets ``lsm._statistics`` itself on the
batch's converged state (its error, or its answer); a pair that does not converge gets the
single match's NotConverged with the same history. The ambiguity check is
``ambiguity.assess_steps`` per pair on the stacked NCC scan, its restarts of all pairs run
together through ``match_many``, round by round."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import special

from ..deadline import check_deadline
from ..diagnostics import (
    COUNT_LEVEL_RATIO,
    MAX_SENSITIVITY,
    MIN_REDUNDANCY,
    REDUNDANCY_TOL,
    summarize,
)
from ..errors import EngineError
from ..groups import Groups
from ..result import GroupDiagnostics, Summary, VarianceFactor
from ..stats import TestLevels, binomial_tail, familywise_p_value, variance_factor_test
from . import lsm, lsm_kernels
from . import patches as pt

SAFETY = 1 + 1e-6    # decisions within this factor of a threshold go to the single match
RANK_ROUTE = 1e-6     # relative singular values of the column-scaled design below this (from
# the eigenvalues of the normal matrix, which resolve ratios only down to ≈ √eps ≈ 1e-8, far
# above RANK_RTOL = 1e-11 of the single match's QR test) send the pair to the single match:
# the rank decision is always that of ``LeastSquaresFactor`` on the design itself
CHUNK = 256          # pairs per stack: bounds the memory (≈ 1 MB per pair) and stays in cache


def match_many(patches1: Sequence[np.ndarray], patches2: Sequence[np.ndarray],
               approximate_A: Sequence[np.ndarray], approximate_t: Sequence[np.ndarray],
               radiometric_starts: Sequence[tuple[float, float]] | None = None,
               **options: Any) -> list[lsm.MatchResult | EngineError]:
    """``lsm.match(patches1[i], patches2[i], approximate_A=…[i], approximate_t=…[i],
    **options)`` for every i: its result, or the EngineError it raises;
    ``radiometric_starts[i]`` (if given) is pair i's ``approximate_radiometric``."""
    if radiometric_starts is not None:
        options = {**options, "approximate_radiometric": None}
        rad = [tuple(map(float, r)) for r in radiometric_starts]
    else:
        rad = [tuple(map(float, options.get("approximate_radiometric", (1.0, 0.0))))] \
            * len(patches1)
    out: list[lsm.MatchResult | EngineError | None] = [None] * len(patches1)
    groups: dict[tuple, list[int]] = {}
    for i, (p1, p2) in enumerate(zip(patches1, patches2, strict=True)):
        groups.setdefault((np.shape(p1), np.shape(p2)), []).append(i)
    if _vectorised(options):
        for same_size in groups.values():
            if len(same_size) < 2:
                continue
            for start in range(0, len(same_size), CHUNK):
                idx = same_size[start:start + CHUNK]
                done = _match_stack([patches1[i] for i in idx], [patches2[i] for i in idx],
                                   [approximate_A[i] for i in idx],
                                   [approximate_t[i] for i in idx], [rad[i] for i in idx],
                                   options)
                for i, r in zip(idx, done, strict=True):
                    out[i] = r
    for i, r in enumerate(out):
        if r is None:
            out[i] = _single(patches1[i], patches2[i], approximate_A[i], approximate_t[i],
                             {**options, "approximate_radiometric": rad[i]})
    return out   # type: ignore[return-value]


def _single(p1, p2, A0, t0, options) -> lsm.MatchResult | EngineError:
    try:
        return lsm.match(p1, p2, approximate_A=A0, approximate_t=t0, **options)
    except EngineError as exc:
        return exc


DEFAULTS = dict(mode="symmetric", parameters="affine", radiometric=True,
                approximate_radiometric=(1.0, 0.0), sigma_n=(None, None),
                interpolation="bicubic", interpolation_aware=True, max_iterations=50,
                stop_ratio=0.1, freeze_ratio=0.5, alpha_variance_factor=0.001,
                coarse_to_fine=True, search_start=True, ambiguity=True, alpha_ambiguity=0.05)


def _vectorised(options: dict[str, Any]) -> bool:
    o = {**DEFAULTS, **options}
    s = o["sigma_n"]
    try:
        given = all(v is not None and np.isfinite(v) and v >= 0 for v in s) and max(s) > 0
        omitted = tuple(s) == (None, None)    # (one omitted, one given: the single match)
    except (TypeError, ValueError):
        return False
    return (o["mode"] == "asymmetric" and o["parameters"] in lsm.GEOMETRIC
            and o["interpolation"] in pt.INTERPOLATIONS and (given or omitted)
            and set(options) <= set(DEFAULTS))


# -- the stack --------------------------------------------------------------------------------

def _transforms(kind: str, P: np.ndarray, M0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``lsm._transform`` for P pairs (P×U_g parameters, P×2×2 M0): M (P×2×2), c (P×2)."""
    if kind == "shift":
        return M0.copy(), P[:, :2].copy()
    if kind == "shift_scale":
        return P[:, 2, None, None] * M0, P[:, :2].copy()
    M = np.empty((len(P), 2, 2))
    M[:, 0, 0], M[:, 1, 0], M[:, 0, 1], M[:, 1, 1] = P[:, 0], P[:, 1], P[:, 2], P[:, 3]
    return M, P[:, 4:6].copy()


class _Stack:
    """P asymmetric matching problems of equal patch sizes (``lsm._Problem`` for each)."""

    def __init__(self, G1: np.ndarray, G2: np.ndarray, *, kind: str, radiometric: bool,
                 M0: np.ndarray, sigma: tuple[np.ndarray, np.ndarray], interpolation: str,
                 interpolation_aware: bool) -> None:
        self.G1, self.G2, self.kind, self.radiometric = G1, G2, kind, radiometric
        self.M0, self.sigma, self.interpolation = M0, sigma, interpolation
        self.interpolation_aware = interpolation_aware
        self.ug = len(lsm.GEOMETRIC[kind])
        self.u = self.ug + (2 if radiometric else 0)
        self.X = pt.grid(G1.shape[1:])
        # ∂p2/∂p_k = G_M[k] x + G_c[k] (``lsm._generators``): shift_scale's scale column
        self.M0x = np.einsum("pab,nb->pna", M0, self.X) if kind == "shift_scale" else None
        gx, gy = pt.smoothed_gradient_images(G1, pt.GRADIENT_SMOOTHING)
        self.smooth1_grid = np.stack([gx.reshape(len(G1), -1), gy.reshape(len(G1), -1)], -1)
        self.G1_flat = np.ascontiguousarray(G1.reshape(len(G1), -1), dtype=float)
        self.G2 = np.ascontiguousarray(G2, dtype=float)
        self.M0x_kernel = self.M0x if self.M0x is not None else np.zeros((len(G1), 1, 2))


KIND_CODES = {"shift": 0, "shift_scale": 1, "affine": 2}


@dataclass
class _Runs:
    theta: np.ndarray          # P×U: the last evaluation's θ
    frozen: np.ndarray         # P×N: its overlap mask
    converged: np.ndarray
    failed: np.ndarray         # where the single iteration raises (or a margin is hit)
    raises: np.ndarray         # … and where it surely raises
    phase_fallback: np.ndarray  # a Gauss–Newton step in the estimating-equation phase
    last_gauss_newton: np.ndarray   # … as the last step (statistics with J_n: the single)
    history: list[list[dict[str, Any]]]


def _iterate(st: _Stack, theta0: np.ndarray, names: list[str], *, max_iterations: int,
             stop_ratio: float, freeze_ratio: float, level: float = 0.0, refine: bool = True,
             stop_shift: float | None = None) -> _Runs:
    """``lsm._iterate`` for every pair of the stack, each with its own state: one compiled
    pass (``lsm_kernels.iterate_stack``), the history turned into the single match's."""
    check_deadline()
    lo, hi = pt.support_margin(st.interpolation)
    (theta, frozen, converged, failed, reason, fallback, last_gn, h_len, h_it, h_theta,
     h_omega, h_n, h_rmax, h_kmax, h_gn, h_frozen) = lsm_kernels.iterate_stack(
        st.G1_flat, st.smooth1_grid, st.G2, st.X, np.ascontiguousarray(st.M0, dtype=float),
        st.M0x_kernel, np.ascontiguousarray(theta0, dtype=float),
        np.ascontiguousarray(st.sigma[0], dtype=float),
        np.ascontiguousarray(st.sigma[1], dtype=float), KIND_CODES[st.kind], st.radiometric,
        st.interpolation == "bicubic", st.interpolation_aware, st.ug, lo, hi,
        pt.INSIDE_TOLERANCE, int(max_iterations), float(stop_ratio), float(freeze_ratio),
        bool(refine), -1.0 if stop_shift is None else float(stop_shift), lsm.MIN_OVERLAP,
        lsm.SWITCH_RATIO, lsm.UNFREEZE_RATIO, lsm.MAX_REFREEZE, lsm.INDEFINITE_TOL, SAFETY,
        RANK_ROUTE)
    check_deadline()
    u = theta0.shape[1]
    values = h_theta.tolist()
    history = [[{"iteration": int(h_it[p, j]), "level": level,
                 "step": "gauss_newton" if h_gn[p, j] else "estimating_equation",
                 "values": values[p][j], "omega": float(h_omega[p, j]),
                 "variance_factor": float(h_omega[p, j]) / max(int(h_n[p, j]) - u, 1),
                 "n_observations": int(h_n[p, j]), "max_step_ratio": float(h_rmax[p, j]),
                 "max_step_parameter": names[h_kmax[p, j]],
                 "overlap_frozen": bool(h_frozen[p, j])} for j in range(h_len[p])]
               for p in range(len(theta0))]
    return _Runs(theta=theta, frozen=frozen, converged=converged, failed=failed,
                 raises=np.isin(reason, (1, 2)), phase_fallback=fallback,
                 last_gauss_newton=last_gn, history=history)


def _coarse_to_fine(G1: np.ndarray, G2: np.ndarray, *, radiometric: bool, M0: np.ndarray,
                    c0: np.ndarray, rad0: np.ndarray, sigma: tuple[np.ndarray, np.ndarray],
                    interpolation: str, history: list[list[dict]]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``lsm._coarse_to_fine`` (asymmetric) for the stack; a level whose single iteration
    raises leaves the previous start, as there. Returns c, rad and where a decision was
    within the safety margin (→ the single match)."""
    names = lsm.GEOMETRIC["shift"] + (lsm.RADIOMETRIC if radiometric else [])
    c, rad = c0.copy(), rad0.copy()
    unsure = np.zeros(len(G1), bool)
    for level in lsm.pyramid_levels(G1.shape[1:]):
        f = 1 / (2 * np.sqrt(np.pi) * level)
        st = _Stack(lsm._smooth(G1, level), lsm._smooth(G2, level), kind="shift",
                    radiometric=radiometric, M0=M0, sigma=(sigma[0] * f, sigma[1] * f),
                    interpolation=interpolation, interpolation_aware=False)
        theta = np.concatenate([c, rad], 1) if radiometric else c.copy()
        run = _iterate(st, theta, names, max_iterations=lsm.COARSE_ITERATIONS,
                       stop_ratio=lsm.COARSE_STOP, freeze_ratio=0.5, level=level,
                       refine=False, stop_shift=lsm.COARSE_STOP_SHIFT * level)
        # a failed level: the single one surely raises (skipped there too), or a margin
        # was hit (unsure: the single match decides)
        unsure |= run.failed & ~run.raises
        keep = ~run.failed
        th = run.theta             # as there: the θ of the last evaluation
        keep &= np.all(np.isfinite(th), axis=1)
        for p in np.flatnonzero(keep):
            history[p].extend(run.history[p])
        c[keep] = th[keep, :2]
        if radiometric:
            rad[keep] = th[keep, 2:4]
    return c, rad, unsure


def _textured(patches1: Sequence[Any], sigma: np.ndarray) -> np.ndarray:
    """Where ``lsm.texture_check`` passes for sure (both eigenvalues of the structure tensor
    of the central-difference gradients above its threshold by the safety factor), for all
    patches at once; elsewhere (or if the patches do not stack as finite numbers) the check
    itself decides."""
    try:
        G = np.asarray(patches1, dtype=float)
    except (TypeError, ValueError):
        return np.zeros(len(patches1), bool)
    if G.ndim != 3 or min(G.shape[1:]) < 2 or not np.all(np.isfinite(G)):
        return np.zeros(len(patches1), bool)
    gy, gx = np.gradient(G, axis=(1, 2))
    S = np.empty((len(G), 2, 2))
    S[:, 0, 0] = np.einsum("pij,pij->p", gx, gx)
    S[:, 1, 1] = np.einsum("pij,pij->p", gy, gy)
    S[:, 0, 1] = S[:, 1, 0] = np.einsum("pij,pij->p", gx, gy)
    n = G.shape[1] * G.shape[2]
    noise = lsm.TEXTURE_FACTOR * n * sigma * sigma * pt.CENTRAL_DIFFERENCE_NOISE
    tiny = 1e-12 * np.maximum(1.0, np.max(np.abs(G), axis=(1, 2))) ** 2 * n
    return np.linalg.eigvalsh(S)[:, 0] > SAFETY * np.maximum(noise, tiny)


def _checked_stacks(patches1: Sequence[Any], patches2: Sequence[Any]
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """Both patch lists as float stacks when every patch passes ``lsm.as_patch`` (finite,
    within ±MAX_GREY, of an admissible size), checked at once; None: some patch may not
    (then each is checked on its own, for its own error)."""
    try:
        S1 = np.asarray(patches1, dtype=float)
        S2 = np.asarray(patches2, dtype=float)
    except (TypeError, ValueError):
        return None
    for S in (S1, S2):
        if not (S.ndim == 3 and min(S.shape[1:]) >= lsm.MIN_SIZE
                and S.shape[1] * S.shape[2] <= lsm.MAX_PIXELS
                and np.all(np.abs(S) <= lsm.MAX_GREY)):     # (False for NaN, ±inf)
            return None
    return S1, S2


# -- one stack, start to end ------------------------------------------------------------------

def _match_stack(patches1, patches2, As, ts, rads, options) -> list[lsm.MatchResult | None]:
    o = {**DEFAULTS, **options}
    P = len(patches1)
    out: list[lsm.MatchResult | None] = [None] * P
    kind, radiometric = o["parameters"], o["radiometric"]
    names = lsm.GEOMETRIC[kind] + (lsm.RADIOMETRIC if radiometric else [])
    given = tuple(o["sigma_n"])
    omitted = (given[0] is None, given[1] is None)
    ok = np.ones(P, bool)
    G1 = np.zeros((P, *np.shape(patches1[0])))
    G2 = np.zeros((P, *np.shape(patches2[0])))
    A0 = np.tile(np.eye(2), (P, 1, 1))
    t0 = np.zeros((P, 2))
    S1, S2 = np.zeros(P), np.zeros(P)
    infos: list[list[dict]] = [[] for _ in range(P)]
    stacked = _checked_stacks(patches1, patches2)
    for p in range(P):
        try:     # the single match's input checks: a failing pair is matched singly
            if stacked is not None:    # (all passed ``lsm.as_patch``'s checks at once)
                g1, g2 = stacked[0][p], stacked[1][p]
            else:
                g1 = lsm.as_patch(patches1[p], ("patch1",))
                g2 = lsm.as_patch(patches2[p], ("patch2",))
            a = np.asarray(As[p], dtype=float)
            t = np.asarray(ts[p], dtype=float)
            # the noise of each pair (``lsm._noise``: given, or the single-patch estimate,
            # one common σ when both are omitted)
            S1[p], i1 = lsm.patch_noise(g1, given[0], ("sigma_n", 0))
            S2[p], i2 = lsm.patch_noise(g2, given[1], ("sigma_n", 1))
        except (EngineError, TypeError, ValueError):
            ok[p] = False
            continue
        infos[p] = [i1, i2]
        if all(omitted):
            S1[p] = S2[p] = min(S1[p], S2[p])
        if a.shape != (2, 2) or t.shape != (2,) or not (
                np.all(np.isfinite(a)) and np.all(np.isfinite(t))
                and abs(np.linalg.det(a)) >= 1e-12) or not (S1[p] > 0 or S2[p] > 0):
            ok[p] = False
            continue
        G1[p], G2[p], A0[p], t0[p] = g1, g2, a, t
    s_texture = np.where(S1 > 0, S1, S2)
    textured = _textured(patches1, s_texture)
    for p in np.flatnonzero(ok & ~textured):
        try:
            lsm.texture_check(G1[p], float(s_texture[p]), names, ("patch1",))
        except EngineError:
            ok[p] = False
    rad_start = np.array(rads, dtype=float).reshape(P, 2)
    if radiometric:
        ok &= rad_start[:, 0] > 0      # else the single match's error
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    G1, G2, A0, t0 = G1[idx], G2[idx], A0[idx], t0[idx]
    K = len(idx)
    s1, s2 = S1[idx], S2[idx]
    info = [infos[i] for i in idx]
    starts = [{"approximate_t": t0[k].tolist(), "ncc_search": False} for k in range(K)]
    scanned = None
    c0 = t0.copy()
    near = np.zeros(K, bool)
    if o["search_start"]:
        from .ambiguity import scan
        rho, pos = scanned = scan(G1, G2)
        near = np.max(np.abs(A0 - np.eye(2)), axis=(1, 2)) < lsm.SEARCH_MAX_DISTORTION
        for k in np.flatnonzero(near):
            c0[k] = lsm.search_start_position((rho[k], pos), t0[k], starts[k])
    rad0 = rad_start[idx]
    history: list[list[dict]] = [[] for _ in range(K)]
    unsure = np.zeros(K, bool)
    coarse = np.full(K, bool(o["coarse_to_fine"]))
    if o["coarse_to_fine"] and scanned is not None:
        for k in np.flatnonzero(near):
            coarse[k] = lsm.coarse_needed((scanned[0][k], scanned[1]), c0[k], starts[k])
    cf = np.flatnonzero(coarse)
    if cf.size:
        sub: list[list[dict]] = [[] for _ in cf]
        c0[cf], rad0[cf], unsure[cf] = _coarse_to_fine(
            G1[cf], G2[cf], radiometric=radiometric, M0=A0[cf], c0=c0[cf], rad0=rad0[cf],
            sigma=(s1, s2), interpolation=o["interpolation"], history=sub)
        for k, h in zip(cf, sub, strict=True):
            history[k] = h
    theta = np.stack([lsm._start_geometric(kind, A0[k], c0[k]) for k in range(K)])
    if radiometric:
        theta = np.concatenate([theta, rad0], 1)
    st = _Stack(G1, G2, kind=kind, radiometric=radiometric, M0=A0, sigma=(s1, s2),
                interpolation=o["interpolation"], interpolation_aware=o["interpolation_aware"])
    run = _iterate(st, theta, names, max_iterations=o["max_iterations"],
                   stop_ratio=o["stop_ratio"], freeze_ratio=o["freeze_ratio"])
    good = run.converged & ~unsure
    lazy = all(omitted)     # (the answers of the noise's last round only)
    results: dict[int, Any] = dict(_statistics(
        st, run, np.flatnonzero(good), names, history, A0=A0, info=info,
        alpha=o["alpha_variance_factor"], stop_ratio=o["stop_ratio"], lazy=lazy))
    for k in np.flatnonzero(good):
        if k not in results:    # a check failed or was close: the single statistics
            r = _single_statistics(st, run, int(k), names, history[k], A0=A0[k], info=info,
                                   o=o)
            results[k] = (r.variance_factor, lambda r=r: r) \
                if lazy and not isinstance(r, EngineError) else r
    for k in np.flatnonzero(~run.converged & ~run.failed & ~unsure):
        results[k] = lsm.not_converged(history[k] + run.history[k], o["max_iterations"],
                                       o["stop_ratio"])
    for k, r in list(results.items()):
        if isinstance(r, EngineError):
            out[int(idx[k])] = r
            del results[k]
    if all(omitted):
        for k in _noise_from_residuals(results, st, run, names, history, A0=A0, info=info,
                                       o=o):
            del results[k]      # (matched singly)
    restart = dict(mode="asymmetric", parameters=kind, radiometric=radiometric,
                   interpolation=o["interpolation"],
                   interpolation_aware=o["interpolation_aware"],
                   max_iterations=o["max_iterations"], stop_ratio=o["stop_ratio"],
                   freeze_ratio=o["freeze_ratio"],
                   alpha_variance_factor=o["alpha_variance_factor"])
    for k, r in results.items():
        r.start = starts[k]
    if o["ambiguity"]:
        _ambiguity(results, G1, G2, scanned, alpha=o["alpha_ambiguity"], options=restart)
    for k, r in results.items():
        out[int(idx[k])] = r
    return out


def _noise_from_residuals(results: dict[int, Any], st: _Stack, run: _Runs,
                          names: list[str], history: list[list[dict]], *, A0: np.ndarray,
                          info: list[list[dict]], o: dict[str, Any]) -> list[int]:
    """``lsm._noise_from_residuals`` with both noises omitted, for the stack's results
    (``_statistics``' lazy ones: the variance factor, the answer's builder): the common σ
    scaled by √σ̂0², the iteration and statistics again, twice at most, all pairs of a round
    together; the answers built at the end. Returns the pairs for the single match (an
    iteration that would raise, a decision within the safety margin, a check failed, a σ̂
    not positive)."""
    keys = np.array(sorted(results), dtype=np.int64)
    sig = st.sigma[0][keys].astype(float)       # (s1 = s2: one common σ)
    theta = run.theta[keys]
    prefix = [history[k] + run.history[k] for k in keys]
    single: list[int] = []
    live = np.ones(len(keys), bool)      # still in the rounds
    for _ in range(2):
        act = np.flatnonzero(live)
        if act.size == 0:
            break
        sig[act] *= np.sqrt([results[int(keys[j])][0] for j in act])
        bad = act[~(sig[act] > 0) | ~np.isfinite(sig[act])]
        single += [int(keys[j]) for j in bad]
        live[bad] = False
        act = np.flatnonzero(live)
        if act.size == 0:
            break
        sel = keys[act]
        sub = _Stack(st.G1[sel], st.G2[sel], kind=st.kind, radiometric=st.radiometric,
                     M0=A0[sel], sigma=(sig[act], sig[act]), interpolation=st.interpolation,
                     interpolation_aware=st.interpolation_aware)
        r2 = _iterate(sub, theta[act], names, max_iterations=o["max_iterations"],
                      stop_ratio=o["stop_ratio"], freeze_ratio=o["freeze_ratio"])
        for j in np.flatnonzero(r2.failed):       # the single iteration raises, or unsure
            single.append(int(sel[j]))
            live[act[j]] = False
        for j in np.flatnonzero(~r2.converged & ~r2.failed):
            live[act[j]] = False                  # as there: the previous round's answer
        conv = np.flatnonzero(r2.converged)
        done = _statistics(sub, r2, conv, names, [prefix[j] for j in act], A0=A0[sel],
                           info=[info[k] for k in sel], alpha=o["alpha_variance_factor"],
                           stop_ratio=o["stop_ratio"], lazy=True)
        for j in conv:
            if j in done:
                results[int(sel[j])] = done[j]
                theta[act[j]] = r2.theta[j]
            else:                                 # a check failed or was close
                single.append(int(sel[j]))
                live[act[j]] = False
    for j, k in enumerate(keys):
        if int(k) not in single:
            results[int(k)] = lsm.noise_report(results[int(k)][1](), [float(sig[j])] * 2,
                                               (True, True), info[int(k)])
    return single


def _ambiguity(results: dict[int, lsm.MatchResult], G1: np.ndarray, G2: np.ndarray,
               scanned: tuple[np.ndarray, np.ndarray] | None, *, alpha: float,
               options: dict[str, Any]) -> None:
    """``lsm.assess_ambiguity`` for every result, the restarts of all matches together
    (round by round: a second candidate is restarted when the first was not a different
    solution)."""
    from .ambiguity import assess_steps, local_maxima, scan
    if results and scanned is None:
        scanned = scan(G1, G2)
    peaks = local_maxima(scanned[0]) if results else None
    steps = {k: assess_steps(r, G1[k], G2[k], alpha=alpha, scanned=(scanned[0][k], scanned[1]),
                             peaks=peaks[k]) for k, r in results.items()}
    pending: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def advance(k: int, sent: Any) -> None:
        try:
            pending[k] = next(steps[k]) if sent is None else steps[k].send(sent)
        except StopIteration as done:
            lsm.apply_ambiguity(results[k], done.value)

    for k in steps:
        advance(k, None)
    while pending:
        keys = list(pending)
        requests = [pending.pop(k) for k in keys]
        others = match_many([G1[k] for k in keys], [G2[k] for k in keys],
                            [a for a, _ in requests], [t for _, t in requests],
                            radiometric_starts=[(results[k].contrast, results[k].brightness)
                                                for k in keys],
                            **{**lsm.restart_options(results[keys[0]], options),
                               "approximate_radiometric": (1.0, 0.0)})
        for k, other in zip(keys, others, strict=True):
            advance(k, other)


def _single_statistics(st: _Stack, run: _Runs, k: int, names: list[str],
                       history: list[dict], *, A0: np.ndarray, info: list[list[dict]],
                       o: dict[str, Any]) -> lsm.MatchResult | EngineError:
    """``lsm._statistics`` itself for pair k of the converged stack (its result or error)."""
    prob = lsm._Problem(st.G1[k], st.G2[k], mode="asymmetric", kind=st.kind,
                        radiometric=st.radiometric, M0=A0,
                        sigma=(float(st.sigma[0][k]), float(st.sigma[1][k])),
                        interpolation=st.interpolation,
                        interpolation_aware=st.interpolation_aware)
    try:
        ev = prob.evaluate(run.theta[k], run.frozen[k])
        w = 1 / np.sqrt(ev.var)
        Ninv = lsm.LeastSquaresFactor(ev.J * w[:, None], names, path=("patch1",)).covariance()
        rw = ev.e * w
        r = lsm._Run(theta=run.theta[k], ev=ev, Ninv=Ninv, omega=float(rw @ rw),
                     converged=True, history=run.history[k])
        return lsm._statistics(prob, r, names, history + run.history[k], A0=A0,
                               info=(info[k][0], info[k][1]),
                               alpha_variance_factor=o["alpha_variance_factor"],
                               stop_ratio=o["stop_ratio"])
    except EngineError as exc:
        return exc


def _condition(A: np.ndarray, det: float) -> float:
    """The 2-norm condition number of the 2×2 matrix A (det > 0): s_max / s_min from
    s_max² + s_min² = ‖A‖_F², s_max s_min = det."""
    f = float(np.sum(A * A))
    s_max2 = 0.5 * (f + np.sqrt(max(f * f - 4 * det * det, 0.0)))
    return s_max2 / det


class DeferredSummary(lsm.MatchResult):
    """A ``MatchResult`` whose ``summary`` is built on first access (``defer``): a batch
    pair whose verdict is ``ok`` for sure (``_Diagnoses.ok_for_sure``) answers its verdict
    without the thousand-pixel summary, which the compact keypoint answer does not show."""

    _later: Any = None
    _summary: Summary | None = None
    _verdict: str | None = None

    @property  # type: ignore[override]
    def summary(self) -> Summary | None:
        if self._later is not None:
            later, self._later = self._later, None
            self._summary = later()
        return self._summary

    @summary.setter
    def summary(self, value: Summary | None) -> None:
        self._later, self._summary = None, value

    def defer(self, later: Any, verdict: str) -> None:
        self._later, self._verdict = later, verdict

    @property
    def verdict(self) -> str | None:
        return self._verdict if self._later is not None else super().verdict


class _Diagnoses:
    """``diagnose_groups`` for the scalar observations of every pair at once (Σ diagonal
    with σ_i² = ``var``, hat diagonal h): its one-dimensional branch (Förstner ch. 6:
    redundancy r_i = 1 − h_i, w-test −w_i/√m_i with m_i = (1 − h_i)/σ_i², MDB δ0/√m_i,
    sensitivity √(h_i/(1 − h_i))) on the P×N arrays, the same operations in the same
    order; ``of(j, mask, kappa)`` is pair j's ``GroupDiagnostics`` of its overlap pixels."""

    def __init__(self, e: np.ndarray, var: np.ndarray, h: np.ndarray) -> None:
        levels = TestLevels()
        self.delta0, self.crit = levels.delta0, levels.chi2_critical(1)
        self.alpha1, self.alpha_familywise = levels.alpha(1), levels.options.alpha_familywise
        with np.errstate(divide="ignore", invalid="ignore"):
            sig = np.sqrt(var)
            s2 = sig ** 2
            wb = 1.0 / s2
            m = wb - h / s2
            r = m / wb
            self.ok = r > REDUNDANCY_TOL
            wi = e / sig / sig
            chi2 = wi * wi / m
            nan = np.where(self.ok, 1.0, np.nan)
            self.chi2 = chi2 * nan
            self.test = -wi / np.sqrt(m) * nan
            self.p = special.erfc(np.sqrt(0.5 * chi2)) * nan
            self.err = -wi / m * nan
            self.mdb = self.delta0 / np.sqrt(m) * nan
            self.sens = np.sqrt(np.clip(wb - m, 0.0, None) / m) * nan
        self.e, self.red, self.red_min = e, 1 - h, np.clip(r, 0.0, 1.0)

    def plain(self, valid: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per pair (the overlap ``valid``): whether every pixel is tested and every value
        finite, the largest |w-test|, the smallest redundancy number, the largest sensitivity,
        the number of pixels failing the outlier test and of pixels tested — what
        ``summarize`` bases the verdict on (``ok_for_sure``)."""
        with np.errstate(invalid="ignore"):
            finite = np.all((self.ok & np.isfinite(self.test) & np.isfinite(self.red_min)
                             & np.isfinite(self.sens)) | ~valid, axis=1)
            max_test = np.where(valid, np.abs(self.test), -np.inf).max(axis=1)
            min_red = np.where(valid, self.red_min, np.inf).min(axis=1)
            max_sens = np.where(valid, self.sens, -np.inf).max(axis=1)
            n_out = np.sum(valid & self.ok & (self.chi2 > self.crit), axis=1)
        return finite, max_test, min_red, max_sens, n_out, valid.sum(axis=1)

    def ok_for_sure(self, test_accepted: bool, finite: bool, max_test: float,
                    min_red: float, max_sens: float, n_out: int, n_tested: int) -> bool:
        """Whether ``summarize`` of this pair surely gives the verdict ``ok``: the variance
        factor test accepts, every pixel is tested, the familywise p of the largest w-test
        (at the maximum: the summary's extreme is within ``TIE_RTOL`` below it, its p not
        smaller) is above ``alpha_familywise`` with the safety margin, the count of
        rejections is not more than chance explains (the summary's own expression), the
        smallest redundancy number and the largest sensitivity are within their limits.
        False: the summary itself decides."""
        if not (test_accepted and finite and n_tested > 0 and min_red >= MIN_REDUNDANCY
                and max_sens <= MAX_SENSITIVITY):
            return False
        if not familywise_p_value(float(max_test), {1: int(n_tested)}) \
                >= SAFETY * self.alpha_familywise:
            return False
        if n_out:
            expected = float(int(n_tested) * self.alpha1)
            if not binomial_tail(int(n_out) - 1, int(n_tested), expected / int(n_tested)) \
                    >= COUNT_LEVEL_RATIO * self.alpha_familywise * SAFETY:
                return False
        return True

    def of(self, j: int, mask: np.ndarray, kappa: float) -> GroupDiagnostics:
        n = int(mask.sum())
        ok = self.ok[j][mask]
        chi2 = self.chi2[j][mask]
        reasons = {int(g): "the redundancy of this group is zero: it is not controlled by the "
                   "other observations, so an error in it can be neither detected nor "
                   "estimated" for g in np.flatnonzero(~ok)}
        return GroupDiagnostics(
            groups=Groups(n), residual=self.e[j][mask], estimated_error=self.err[j][mask],
            redundancy=self.red[j][mask], redundancy_min=self.red_min[j][mask],
            test_statistic=self.test[j][mask], chi2=chi2, p_value=self.p[j][mask],
            mdb=self.mdb[j][mask], sensitivity=self.sens[j][mask],
            sensitivity_of_interest=None, outlier=ok & (chi2 > self.crit), available=ok,
            reasons=reasons, critical_values={1: self.crit}, alpha_by_dimension={1: self.alpha1},
            delta0=self.delta0, alpha_familywise=self.alpha_familywise,
            normal_condition=kappa)


def _statistics(st: _Stack, run: _Runs, good: np.ndarray, names: list[str],
                history: list[list[dict]], *, A0: np.ndarray, info: list[list[dict]],
                alpha: float, stop_ratio: float, lazy: bool = False) -> dict[int, Any]:
    """``lsm._statistics`` (asymmetric) for the converged pairs ``good``; a pair failing a
    check is left to the single match (which raises the error). ``lazy``: per pair its
    variance factor and a function that builds its answer (the rounds of an omitted noise
    need the variance factor only)."""
    if good.size == 0:
        return {}
    ug, u = st.ug, st.u
    s1, s2 = st.sigma
    lo, hi = pt.support_margin(st.interpolation)
    # a Gauss–Newton last step: the estimate is the least squares one with J_n, its
    # statistics too (as there)
    ok, cov, r_eff, vf, omega, n, kappa, e, var, W, h, valid = lsm_kernels.statistics_stack(
        st.G1_flat, st.smooth1_grid, st.G2, st.X, np.ascontiguousarray(st.M0, dtype=float),
        st.M0x_kernel, np.asarray(good, dtype=np.int64),
        np.ascontiguousarray(run.theta[good]), np.ascontiguousarray(run.frozen[good]),
        np.ascontiguousarray(run.last_gauss_newton[good]),
        np.ascontiguousarray(s1, dtype=float), np.ascontiguousarray(s2, dtype=float),
        KIND_CODES[st.kind], st.radiometric, st.interpolation == "bicubic",
        st.interpolation_aware, ug, lo, hi, pt.INSIDE_TOLERANCE, lsm.MIN_OVERLAP,
        lsm.INDEFINITE_TOL * SAFETY, RANK_ROUTE)
    w = np.sqrt(W)
    values = run.theta[good]
    cov_full = cov
    out: dict[int, Any] = {}
    diagnoses = _Diagnoses(e, var, h)
    plain = diagnoses.plain(valid)
    # ``lsm._residual_summary`` of every pair, in columns over its overlap pixels
    with np.errstate(divide="ignore", invalid="ignore"):
        n_valid = np.maximum(valid.sum(axis=1), 1)
        r_all = np.clip(1 - h, 1e-12, None)
        ew = e * w
        z_abs = np.where(valid, np.abs(ew / np.sqrt(r_all)), -1.0)
        at = z_abs.argmax(axis=1)
        z_max = z_abs[np.arange(len(at)), at]
        rms = np.sqrt(np.where(valid, ew * ew, 0.0).sum(axis=1) / n_valid)
        r_min = np.where(valid, r_all, np.inf).min(axis=1)
        r_mean = np.where(valid, r_all, 0.0).sum(axis=1) / n_valid
    t_inside = pt.inside(st.G2.shape[1:], values[:, 4:6] if st.kind == "affine"
                         else values[:, :2], st.interpolation)

    def build(j: int, k: int, vals: np.ndarray, cf: np.ndarray, A: np.ndarray,
              t: np.ndarray, it_t: int, a: float, b: float) -> lsm.MatchResult:
        """Pair k's answer (row j of the arrays)."""
        m = valid[j]
        vj = float(vf[j])
        test = variance_factor_test(vj, float(r_eff[j]), alpha)
        row, col = divmod(int(at[j]), st.G1.shape[2])
        residuals = {"rms_whitened": float(rms[j]), "max_abs_normalised": float(z_max[j]),
                     "at": [row, col], "min_redundancy_number": float(r_min[j]),
                     "mean_redundancy_number": float(r_mean[j])}
        main = run.history[k]
        hist = history[k] + main
        pc = cf[it_t:it_t + 2, it_t:it_t + 2].copy()
        vfac = VarianceFactor(estimate=vj, redundancy=round(float(r_eff[j])),
                              omega=vj * float(r_eff[j]), test=test)
        def later() -> Summary:
            return summarize(diagnoses.of(j, m, float(kappa[j])), vfac, False)

        sure = diagnoses.ok_for_sure(test.accepted, bool(plain[0][j]), *(
            c[j] for c in plain[1:]))
        result = DeferredSummary(
            mode="asymmetric", parameter_set=st.kind, radiometric=st.radiometric,
            interpolation=st.interpolation, interpolation_aware=st.interpolation_aware,
            names=names, values=np.asarray(vals, dtype=float), covariance_theoretical=cf,
            covariance_empirical=vj * cf, A=A, t=t, contrast=float(a), brightness=float(b),
            variance_factor=vj, omega=float(omega[j]), redundancy=int(n[j]) - u,
            redundancy_effective=float(r_eff[j]), variance_factor_test=test,
            n_observations=int(n[j]), sigma_n=(float(s1[k]), float(s2[k])),
            noise=[dict(i) for i in info[k]],
            stopping={"criterion": "max_step_ratio", "rule": "max_u |delta_u|/sigma_u < "
                      f"{stop_ratio} (Förstner ch. 28, Algorithm 5, step 8) with the overlap "
                      "unchanged",
                      "threshold": stop_ratio, "max_step_ratio": hist[-1]["max_step_ratio"],
                      "parameter": hist[-1]["max_step_parameter"],
                      "iterations": len(main) - 1},
            history=hist, half=None, point_covariance_theoretical=pc,
            point_covariance_empirical=vj * pc, residuals=residuals,
            summary=None if sure else later())
        if sure:
            result.defer(later, "ok")
        return result

    for j in np.flatnonzero(ok):
        k = int(good[j])
        vals = values[j]
        cf = cov_full[j]
        if st.kind == "affine":
            A = np.array([[vals[0], vals[2]], [vals[1], vals[3]]])
            t, it_t = vals[4:6].copy(), 4
        else:
            A = (vals[2] if st.kind == "shift_scale" else 1.0) * A0[k]
            t, it_t = vals[:2].copy(), 0
        a, b = (vals[ug], vals[ug + 1]) if st.radiometric else (1.0, 0.0)
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        if not (det > 1e-6 * SAFETY and _condition(A, det) < lsm.MAX_CONDITION / SAFETY):
            continue      # (these checks fail in the single match: its error)
        if st.radiometric:
            sa = float(np.sqrt(max(cf[ug, ug] * max(vf[j], 1.0), 0.0)))
            if not a > SAFETY * lsm.CONTRAST_Z * sa:
                continue
        if not t_inside[j]:
            continue
        dg = np.diag(cf)
        if not (np.all(dg >= 0) and np.all(np.isfinite(np.sqrt(dg)))
                and np.all(np.isfinite(vals))):
            continue
        args = (j, k, vals, cf, A, t, it_t, a, b)
        out[k] = (float(vf[j]), functools.partial(build, *args)) if lazy else build(*args)
    return out
