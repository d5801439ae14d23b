"""Networks over the configuration space (issue 20): hypothesis draws 1D, 2D and 3D networks —
random layouts, random mixtures of every observation type, 0 to 3 fixed points, free networks
with datum subsets, direction sets of one or many directions, dense and sparse solvers —
simulates the observations from known coordinates with noise, and compares baarda with the
independent dense reference of ``tests/network_reference.py``: the datum defect and its
freedoms, the redundancy, coordinates, point and orientation covariances, σ̂0², redundancy
numbers and w-tests, or the same refusal. A sample runs in the normal lane, hundreds of
networks in the slow one. Failures it found are kept below as named regression tests."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st

from engine.errors import DegenerateConfiguration, EngineError, RankDeficient
from engine.network import adjust_network
from tests.network_reference import UNITS, Reference, ReferenceRefusal, azimuth, wrap

DATA = Path(__file__).parent / "data"
TYPES = {1: ["height_difference", "coordinates"],
         2: ["distance", "direction", "angle", "coordinates", "azimuth"],
         3: ["height_difference", "distance", "slope_distance", "direction", "angle",
             "zenith_angle", "coordinates", "gnss_baseline", "azimuth"]}
STD = {"height_difference": 0.002, "distance": 0.003, "slope_distance": 0.003,
       "direction": 1e-5, "angle": 1.4e-5, "zenith_angle": 2e-5,
       "azimuth": 1.5e-5}                                              # lengths; angles in rad


def _spd(rng, m, sigma):
    A = rng.normal(size=(m, m))
    C = A @ A.T / m + np.eye(m)
    return sigma ** 2 * C / np.mean(np.diag(C))


def _smallest_angle(h: np.ndarray) -> float:
    """The smallest angle of the triangles of the points h (n×2): nearly collinear triples
    make intersections with two nearby exact solutions (zero redundancy), where two correct
    adjustments may end in different minima."""
    out = np.pi
    for a, b, c in itertools.permutations(range(len(h)), 3):
        u, w = h[b] - h[a], h[c] - h[a]
        cos = u @ w / (np.linalg.norm(u) * np.linalg.norm(w))
        out = min(out, float(np.arccos(np.clip(cos, -1.0, 1.0))))
    return out


def simulate(dim: int, n: int, n_fixed: int, types: list[str], density: float, n_sets: int,
             datum: str, solver: str, unit: str, seed: int, min_angle: float = 5.0,
             partial: bool = False, heights: bool = False, correlated: bool = False
             ) -> tuple[dict, np.ndarray]:
    """A network spec (observations simulated from the true coordinates with noise,
    approximate coordinates within a few cm) and the true coordinates. ``partial``: fixed
    points of 2D and 3D networks fix some axes only (plan or height in 3D, one axis in 2D),
    and datum subsets may name some axes of a point. ``heights``: slope distances, zenith
    angles and height differences between an instrument and a target above the marks
    (``from_dh``, ``to_dh`` of 1–2 m). ``correlated``: one or two ``correlated`` entries of
    2–4 scalar observations with a random correlation (the diagonal their σ², some without
    their own std), and the coordinate observations of two points as one observation."""
    rng = np.random.default_rng(seed)
    while True:                                   # points at least 60 m apart (horizontally)
        if dim == 1:
            T = rng.uniform(-30, 30, size=(n, 1))
            break
        T = np.column_stack([rng.uniform(-500, 500, size=(n, 2)),
                             rng.uniform(-40, 40, size=(n, 1))])[:, :dim]
        h = T[:, :2]
        dist = np.hypot(*(h[:, None, :] - h[None, :, :]).transpose(2, 0, 1))
        if np.min(dist + 1e9 * np.eye(n)) > 60 and _smallest_angle(h) >= np.radians(min_angle):
            break
    T = T + rng.uniform(-2000, 2000, size=dim).round()
    names = [f"P{i}" for i in range(n)]
    fixed = set(rng.choice(n, size=n_fixed, replace=False).tolist())
    orient = rng.uniform(0, 2 * np.pi, size=(n, n_sets))
    u = UNITS[unit]
    obs = []
    pairs = list(itertools.combinations(range(n), 2))

    def noisy(value, sigma):
        return value + rng.normal(0, sigma)

    for a, b in pairs:
        if rng.random() < 0.5:
            a, b = b, a
        for kind in types:
            if kind in ("direction", "angle", "coordinates") or rng.random() > density:
                continue
            o = {"type": kind, "from": names[a], "to": names[b]}
            D = T[b] - T[a]
            if heights and kind in ("height_difference", "slope_distance", "zenith_angle"):
                o["from_dh"], o["to_dh"] = rng.uniform(1.0, 2.0, 2).round(3).tolist()
                D = D + (o["to_dh"] - o["from_dh"]) * np.eye(dim)[-1]
            if kind == "height_difference":
                o.update(value=noisy(D[-1], STD[kind]), std=STD[kind])
            elif kind == "distance":
                o.update(value=noisy(np.hypot(D[0], D[1]), STD[kind]), std=STD[kind])
            elif kind == "slope_distance":
                o.update(value=noisy(np.linalg.norm(D), STD[kind]), std=STD[kind])
            elif kind == "azimuth":
                val = np.mod(noisy(azimuth(D), STD[kind]), 2 * np.pi)
                o.update(value=val / u, std=STD[kind] / u)
            elif kind == "zenith_angle":
                z = np.arccos(D[2] / np.linalg.norm(D))
                o.update(value=noisy(z, STD[kind]) / u, std=STD[kind] / u)
            elif kind == "gnss_baseline":
                C = _spd(rng, 3, 0.004)
                o.update(value=(D + np.linalg.cholesky(C) @ rng.normal(size=3)).tolist(),
                         covariance=C.tolist())
            obs.append(o)
    if "direction" in types:
        for s in range(n):
            targets = [t for t in range(n) if t != s and rng.random() < density]
            for t in targets:
                k = int(rng.integers(n_sets))
                val = noisy(azimuth(T[t] - T[s]) - orient[s, k], STD["direction"])
                obs.append({"type": "direction", "station": names[s], "to": names[t],
                            "set": f"{names[s]}/{k}", "value": np.mod(val, 2 * np.pi) / u,
                            "std": STD["direction"] / u})
    if "angle" in types:
        for s in range(n):
            for f, t in itertools.combinations([p for p in range(n) if p != s], 2):
                if rng.random() < density / 2:
                    val = noisy(azimuth(T[t] - T[s]) - azimuth(T[f] - T[s]), STD["angle"])
                    obs.append({"type": "angle", "station": names[s], "from": names[f],
                                "to": names[t], "value": np.mod(val, 2 * np.pi) / u,
                                "std": STD["angle"] / u})
    if "coordinates" in types:
        for p in range(n):
            if p not in fixed and rng.random() < 0.3:
                C = _spd(rng, dim, 0.02)
                val = T[p] + np.linalg.cholesky(C) @ rng.normal(size=dim)
                obs.append({"type": "coordinates", "point": names[p], "value": val.tolist(),
                            "covariance": C.tolist()})
    if correlated and "coordinates" in types:      # two points' coordinates, correlated
        pair = [p for p in range(n) if p not in fixed][:2]
        if len(pair) == 2:
            C = _spd(rng, 2 * dim, 0.02)
            val = T[pair].ravel() + np.linalg.cholesky(C) @ rng.normal(size=2 * dim)
            obs.append({"type": "coordinates", "points": [names[p] for p in pair],
                        "value": val.tolist(), "covariance": C.tolist()})
    rng.shuffle(obs)
    entries = []
    scalar = [k for k, o in enumerate(obs) if o["type"] not in ("coordinates", "gnss_baseline")]
    if correlated and len(scalar) >= 2:
        rng.shuffle(scalar)
        for _ in range(int(rng.integers(1, 3))):
            size = min(int(rng.integers(2, 5)), len(scalar))
            ids, scalar = sorted(scalar[:size], reverse=rng.random() < 0.5), scalar[size:]
            if len(ids) < 2:
                break
            sd = np.array([obs[k]["std"] for k in ids])
            R = _spd(rng, len(ids), 1.0)
            R = R / np.sqrt(np.outer(np.diag(R), np.diag(R)))
            entries.append({"observations": [int(k) for k in ids],
                            "covariance": (R * np.outer(sd, sd)).tolist()})
            for k in ids:
                if rng.random() < 0.5:
                    del obs[k]["std"]
    if not obs:
        obs.append({"type": TYPES[dim][0], "from": names[0], "to": names[1],
                    "value": float(T[1, -1] - T[0, -1]), "std": 0.002}
                   if dim != 2 else {"type": "distance", "from": names[0], "to": names[1],
                                     "value": float(np.hypot(*(T[1] - T[0]))), "std": 0.003})
    approx = T + np.where(np.isin(np.arange(n), list(fixed))[:, None], 0.0,
                          rng.normal(0, 0.03, size=T.shape))
    axes = {2: [["x"], ["y"], ["x", "y"]], 3: [["x", "y"], ["z"], ["x", "y", "z"]]}.get(dim)
    fixes = {p: (axes[int(rng.integers(len(axes)))] if partial and axes else True)
             for p in fixed}
    for p, f in fixes.items():                   # a fixed axis keeps its true value
        approx[p] = np.where([a in f for a in "xyz"[:dim]] if f is not True else True,
                             T[p], T[p] + rng.normal(0, 0.03, size=dim))
    spec = {"dimension": dim, "angle_unit": unit, "solver": solver,
            "points": [{"name": names[p], "coordinates": approx[p].tolist(),
                        "fixed": fixes.get(p, False)} for p in range(n)],
            "observations": obs}
    free = [p for p in range(n) if fixes.get(p) is not True and len(fixes.get(p) or []) < dim]
    spec["relative"] = [[names[a], names[b]] for a, b in pairs if rng.random() < 0.3]
    if entries:
        spec["correlated"] = entries
    if datum == "subset" and len(free) >= 2 and (not fixed or rng.random() < 0.2):
        size = int(rng.integers(2, len(free) + 1))
        chosen = [names[p] for p in rng.choice(free, size, replace=False)]
        if partial and dim > 1:
            def free_axes(nm):
                f = fixes.get(names.index(nm), [])
                return [a for a in "xyz"[:dim] if a not in f]
            chosen = [{"point": nm, "axes": free_axes(nm)[: int(rng.integers(1, len(
                free_axes(nm)) + 1))]} if rng.random() < 0.4 else nm for nm in chosen]
        spec["datum"] = {"points": chosen}
    return spec, T


@st.composite
def networks(draw):
    dim = draw(st.sampled_from([1, 2, 3]))
    n = draw(st.integers(3, 6))
    types = draw(st.lists(st.sampled_from(TYPES[dim]), min_size=1, unique=True))
    return {"dim": dim, "n": n, "n_fixed": draw(st.integers(0, min(3, n - 1))),
            "types": types, "density": draw(st.floats(0.4, 1.0)),
            "n_sets": draw(st.integers(1, 2)), "datum": draw(st.sampled_from(["all", "subset"])),
            "solver": draw(st.sampled_from(["dense", "sparse"])),
            "unit": draw(st.sampled_from(["rad", "gon", "deg"])),
            "seed": draw(st.integers(0, 2 ** 32 - 1)),
            "partial": draw(st.booleans()), "heights": draw(st.booleans()),
            "correlated": draw(st.booleans())}


# -- the comparison -----------------------------------------------------------------------------
def compare(spec: dict) -> str:
    """baarda against the reference on ``spec``; returns what was compared ("adjusted" or the
    refusal) and fails on any disagreement."""
    try:
        ref = Reference(spec).adjust()
        refusal = None
    except ReferenceRefusal as exc:
        ref, refusal = None, exc.kind
    try:
        res = adjust_network(spec)
        error = None
    except DegenerateConfiguration as exc:
        raise AssertionError(f"baarda refused a network the reference adjusts or refuses "
                             f"otherwise ({refusal}): {exc.detail}") from exc
    except EngineError as exc:
        res, error = None, exc
    if refusal == "diverged":
        if error is not None:           # both fail: baarda says why
            assert error.code in {"not_converged", "rank_deficient", "disconnected_network"}, (
                error.code, error.detail)
            return "both diverged"
        # baarda converged where the reference did not: its answer must be a stationary
        # point of the reference's own model, with the same Ω
        reference = Reference(spec)
        order = [res.set_names.index(name) for name in reference.sets]
        omega, gradient = reference.stationarity(
            res.coordinates, res.orientation[order] * UNITS[res.angle_unit])
        assert omega == pytest.approx(res.variance_factor.omega, rel=1e-6, abs=1e-12)
        assert gradient < 1e-6, gradient
        return "checked stationary"
    if refusal is not None:
        assert error is not None, f"the reference refuses ({refusal}), baarda answers"
        expected = {"rank": {"rank_deficient", "not_enough_observations",
                             "disconnected_network"},
                    "datum": {"invalid_input"}, "datum_given": {"invalid_input"}}[refusal]
        if refusal == "rank" and "datum" in spec:    # either refusal may come first
            expected = expected | {"invalid_input"}
        assert error.code in expected, (refusal, error.code, error.detail)
        return refusal
    assert error is None, f"baarda refuses ({error.code}: {error.detail}), the reference adjusts"
    k = ref["k"]
    gauge = res.gauge
    assert (gauge.defect if gauge else 0) == k, (gauge, ref["freedoms"])
    if k:
        assert sorted(gauge.freedoms) == ref["freedoms"]
    vf = res.variance_factor
    assert vf.redundancy == ref["redundancy"]
    d = res.dimension
    std = np.sqrt(np.clip(np.einsum("pii->pi", ref["covariance"]), 0, None))
    scale = np.max(std) if std.size else 1.0
    np.testing.assert_allclose(res.coordinates, ref["coordinates"], rtol=0,
                               atol=1e-5 * scale + 1e-9)
    np.testing.assert_allclose(res.covariance, ref["covariance"], rtol=0,
                               atol=1e-6 * scale ** 2)
    if ref["sigma0_squared"] is not None:
        assert vf.estimate == pytest.approx(ref["sigma0_squared"], rel=1e-6, abs=1e-12)
        np.testing.assert_allclose(res.covariance_empirical,
                                   ref["covariance"] * ref["sigma0_squared"], rtol=0,
                                   atol=1e-6 * scale ** 2 * ref["sigma0_squared"])
    else:
        assert vf.estimate is None
    u = UNITS[res.angle_unit]
    if len(res.set_names):
        ostd = np.sqrt(np.clip(ref["orientation_var"], 0, None))
        np.testing.assert_allclose(res.orientation_std * u, ostd, rtol=1e-5,
                                   atol=1e-6 * ostd.max())
        # the orientation itself lives in the same datum
        np.testing.assert_allclose(wrap(res.orientation * u - ref["orientation"]), 0,
                                   atol=1e-5 * ostd.max() + 1e-12)
    np.testing.assert_allclose(res.relative_covariance, ref["relative"], rtol=0,
                               atol=1e-6 * scale ** 2)
    v = ref["residual"] / np.where(res.observation_angular, u, 1.0)
    assert np.all(np.abs(res.residual - v) <= 1e-5 * res.observation_std + 1e-12)
    diag = res.diagnostics
    np.testing.assert_allclose(diag.redundancy, ref["redundancy_numbers"], rtol=0, atol=1e-6)
    assert diag.redundancy.sum() == pytest.approx(ref["redundancy"], abs=1e-6)
    for g, t in enumerate(ref["tests"]):
        if t is None:
            continue
        if np.isnan(t):
            assert not diag.available[g], g
        else:
            assert diag.available[g], g
            assert diag.test_statistic[g] == pytest.approx(t, rel=1e-5, abs=1e-6), g
    assert d == spec["dimension"]
    # m0′/m0 per type: √(Ω_k / r_k) from the reference's whitened residuals per group
    reference = Reference(spec)
    w2 = (reference.Lw @ ref["residual"]) ** 2
    per: dict[str, list[float]] = {}
    for rows, ids, r in zip(reference.group_rows, reference.groups, ref["redundancy_numbers"],
                            strict=True):
        kinds = {reference.obs[g]["kind"] for g in ids}
        e = per.setdefault(kinds.pop() if len(kinds) == 1 else "correlated", [0.0, 0.0])
        e[0] += float(w2[rows].sum())
        e[1] += float(r)
    got = res.reading["m0_by_type"]
    assert set(got) == set(per)
    for kind, (omega, r) in per.items():
        assert got[kind]["redundancy"] == pytest.approx(r, abs=1e-6)
        if r > 1e-3:
            assert got[kind]["m0_prime_over_m0"] ** 2 * r == pytest.approx(
                omega, rel=1e-5, abs=1e-9 * max(1.0, ref["redundancy"]))
    return "adjusted"


SAMPLE = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
MANY = settings(max_examples=400, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@SAMPLE
@given(networks())
def test_crosscheck_sample(params):
    note(repr(params))
    compare(simulate(**params)[0])


@pytest.mark.slow
@MANY
@given(networks())
def test_crosscheck_many(params):
    note(repr(params))
    compare(simulate(**params)[0])


@pytest.mark.slow  # 40 random networks adjusted
def test_the_draws_mostly_adjust_and_cover_every_case():
    """The generator is informative: most draws are adjusted (not refused), and the sample
    covers free networks with and without datum subsets, fixed points, both solvers and every
    dimension."""
    outcomes = {}
    kinds = set()
    for seed in range(40):
        r = np.random.default_rng(seed)
        dim = int(r.integers(1, 4))
        n = int(r.integers(3, 7))
        types = list(r.choice(TYPES[dim], size=int(r.integers(1, len(TYPES[dim]) + 1)),
                              replace=False))
        spec, _ = simulate(dim, n, int(r.integers(0, min(3, n - 1) + 1)), types, 0.8,
                           int(r.integers(1, 3)), "subset" if seed % 2 else "all",
                           "sparse" if seed % 3 else "dense", "gon", seed)
        out = compare(spec)
        outcomes[out] = outcomes.get(out, 0) + 1
        fixed = sum(p["fixed"] for p in spec["points"])
        kinds.add((dim, fixed > 0, "datum" in spec))
    assert outcomes.get("adjusted", 0) >= 26, outcomes
    assert {k[0] for k in kinds} == {1, 2, 3}


# -- the reference itself -----------------------------------------------------------------------
def test_reference_partials_are_the_derivatives_of_its_observation_functions():
    spec, _ = simulate(3, 5, 1, TYPES[3], 1.0, 2, "all", "dense", "rad", 7, heights=True)
    assert any("from_dh" in o for o in spec["observations"])
    ref = Reference(spec)
    x = ref.start()
    _, J = ref.model(x)
    Jn = np.zeros_like(J)
    for j in range(ref.U):
        h = 1e-4 if j < ref.n_coord else 1e-7
        e = np.zeros(ref.U)
        e[j] = h
        fp, _ = ref.model(x + e)
        fm, _ = ref.model(x - e)
        dv = fp - fm
        dv[ref.angular] = wrap(dv[ref.angular])
        Jn[:, j] = dv / (2 * h)
    np.testing.assert_allclose(J, Jn, rtol=1e-6, atol=1e-9 * np.abs(J).max())


def test_reference_levelling_line_in_closed_form():
    """The reference on a levelling line A(fixed)–B–C with equal σ: B and C each observed
    twice from A's side, closed forms of the two-observation mean."""
    spec = {"dimension": 1, "points": [
        {"name": "A", "coordinates": [0.0], "fixed": True}, {"name": "B", "coordinates": [1.0]}],
        "observations": [{"type": "height_difference", "from": "A", "to": "B", "value": 1.002,
                          "std": 0.002},
                         {"type": "height_difference", "from": "A", "to": "B", "value": 0.998,
                          "std": 0.002}]}
    ref = Reference(spec).adjust()
    assert ref["coordinates"][1, 0] == pytest.approx(1.0, abs=1e-12)
    assert ref["covariance"][1, 0, 0] == pytest.approx(0.002 ** 2 / 2, rel=1e-12)
    assert ref["sigma0_squared"] == pytest.approx(2 * 0.002 ** 2 / 0.002 ** 2, rel=1e-9)
    np.testing.assert_allclose(ref["redundancy_numbers"], [0.5, 0.5], atol=1e-12)


# -- named regression tests -------------------------------------------------------------------
def _regression(name: str) -> dict:
    """A network the cross-check drew when it failed (tests/data, generated by ``simulate``
    before its layouts excluded nearly collinear triples)."""
    return json.loads((DATA / "network_crosscheck_regressions.json").read_text())[name]


def test_3d_two_fixed_points_has_no_datum_defect():
    """Issue 20: A and B fixed, C and D free, direction sets at every point, six slope
    distances and six zenith angles. Seven candidate fields on the six coordinates of C and
    D have a combination that vanishes there; it was taken for a 'rotation about z' (defect
    1, redundancy 15, σ̂0² = 4.67, C's height held at 98.04). The dense reference: no
    defect, redundancy 14, σ̂0² = 0.689, C's height 98.0075 (true 98.00)."""
    spec = json.loads((DATA / "network_3d_two_fixed_points.json").read_text())
    ref = Reference(spec).adjust()
    assert ref["k"] == 0 and ref["redundancy"] == 14
    assert ref["sigma0_squared"] == pytest.approx(0.689, abs=5e-4)
    assert ref["coordinates"][2, 2] == pytest.approx(98.0075, abs=5e-5)
    for solver in ("dense", "sparse"):
        res = adjust_network({**spec, "solver": solver})
        assert res.gauge is None
        assert res.variance_factor.redundancy == 14
        assert res.solver["path"] == solver
        compare({**spec, "solver": solver})


def _vertical_pair(delta: float) -> dict:
    """A and B fixed, B (nearly) vertically above A; C, D free; directions (none between A
    and B), slope distances: a rotation about the vertical through A moves nothing that B's
    observations see when δ = 0."""
    P = {"A": [0.0, 0.0, 0.0], "B": [delta, 0.0, 100.0], "C": [300.0, 50.0, 20.0],
         "D": [80.0, 310.0, -15.0]}
    X = {n: np.array(c) for n, c in P.items()}
    obs = []
    for a, b in itertools.permutations(P, 2):
        if {a, b} != {"A", "B"}:
            obs.append({"type": "direction", "station": a, "to": b, "std": 1e-5,
                        "value": float(azimuth(X[b] - X[a]))})
    for a, b in itertools.combinations(P, 2):
        obs.append({"type": "slope_distance", "from": a, "to": b, "std": 1e-3,
                    "value": float(np.linalg.norm(X[b] - X[a]))})
    return {"dimension": 3, "observations": obs,
            "points": [{"name": n, "coordinates": c, "fixed": n in "AB"} for n, c in P.items()]}


def test_exact_vertical_control_is_a_rotation_defect():
    res = adjust_network(_vertical_pair(0.0))
    assert res.gauge.freedoms == ["rotation about z"]
    assert res.variance_factor.redundancy == 7
    compare(_vertical_pair(0.0))


@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_nearly_vertical_control_is_an_ill_conditioned_datum(solver):
    """B 1 mm off A's vertical (100 m above): the rotation about the vertical is determined
    (a move by one σ changes B's distances by 6.6e-7 σ), but barely: no minimum-norm datum,
    a 422 that says so with the condition number (the reference's singular value of the
    column-scaled design along that rotation gives the same order)."""
    spec = {**_vertical_pair(1e-3), "solver": solver}
    with pytest.raises(DegenerateConfiguration, match="ill-conditioned datum") as info:
        adjust_network(spec)
    assert info.value.extra["freedoms"] == ["rotation about z"]
    ref = Reference(spec)
    x = ref.start()
    _, J = ref.model(x)
    Jw = ref.Lw @ J
    s = np.linalg.svd(Jw / np.linalg.norm(Jw, axis=0), compute_uv=False)
    assert info.value.extra["condition_number"] == pytest.approx(s[0] / s[-1], rel=0.5)
    assert s[-1] / s[0] > 1e-9                     # not a defect for the reference either


def test_control_1_m_off_the_vertical_is_adjusted():
    compare(_vertical_pair(1.0))


def test_heights_unobserved_between_two_fixed_points_are_not_a_datum():
    """3D, A and B fixed, C and D free, horizontal distances only: C's and D's heights are
    undetermined. On two free points the seven candidate fields span every displacement, so
    the heights looked like a datum defect ('translation z, rotation about z, rotation about
    x', then refused as datum points that cannot fix it); they are no datum freedom — those
    fields move the fixed points — and the solver names them."""
    P = {"A": [0.0, 0.0, 10.0], "B": [400.0, 30.0, 12.0], "C": [350.0, 380.0, 8.0],
         "D": [-20.0, 300.0, 15.0]}
    obs = [{"type": "distance", "from": a, "to": b, "std": 0.003,
            "value": float(np.hypot(*np.subtract(P[b], P[a])[:2]))}
           for a, b in itertools.combinations(P, 2)]
    spec = {"dimension": 3, "observations": obs,
            "points": [{"name": n, "coordinates": c, "fixed": n in "AB"} for n, c in P.items()]}
    with pytest.raises(RankDeficient) as info:
        adjust_network(spec)
    assert info.value.extra["null_space"] == [{"C.z": 1.0}, {"D.z": 1.0}]
    assert compare(spec) == "rank"


def test_rotation_about_a_point_held_by_its_coordinate_observation():
    """A 2D free network whose only coordinate observation holds P2: the remaining freedom
    is the rotation about P2's estimate, not about its approximate position. The minimum-norm
    move used the fields of the approximate coordinates, so it changed the fit (Ω 0.152454
    for the optimum's 0.152453) and the coordinates by 1e-5 m."""
    spec = _regression("coordinate_observation_2d")
    assert [o["point"] for o in spec["observations"] if o["type"] == "coordinates"] == ["P2"]
    assert adjust_network(spec).gauge.freedoms == ["rotation"]
    for solver in ("dense", "sparse"):
        assert compare({**spec, "solver": solver}) == "adjusted"


def test_3d_rotation_about_a_point_held_by_its_coordinate_observation():
    spec = _regression("coordinate_observation_3d")
    assert [o["point"] for o in spec["observations"] if o["type"] == "coordinates"] == ["P1"]
    assert adjust_network(spec).gauge.freedoms == ["rotation about z"]
    assert compare(spec) == "adjusted"


def test_rotation_about_the_tilted_axis_of_two_fixed_points_turns_orientations_unequally():
    """3D, two fixed points, one free point, slope distances and single-direction sets: the
    freedom is the rotation about the (tilted) line through the fixed points. It turns the
    azimuths of the directions by different amounts; the minimum-norm move shifted every
    orientation by the same rate, leaving residuals in the directions (Ω 1.192275 for the
    optimum's 1.192264)."""
    spec = _regression("tilted_axis")
    res = adjust_network(spec)
    assert res.gauge.defect == 1
    assert res.variance_factor.omega == pytest.approx(
        Reference(spec).adjust()["sigma0_squared"] * res.variance_factor.redundancy,
        rel=1e-9)
    assert compare(spec) == "adjusted"


@pytest.mark.parametrize("name", ["omega_resolution_1", "omega_resolution_2"])
def test_gauss_newton_steps_below_the_resolution_of_omega_are_taken(name):
    """Small free networks at 2 km from the origin: near the optimum the rounding of the
    residuals makes Ω noisy at 1e-9 (relative), more than the decrease of a 4e-6 σ step, so
    the step halving refused the Gauss–Newton step fifty times: 'no convergence'."""
    spec = _regression(name)
    res = adjust_network(spec)
    assert res.convergence.iterations < 15
    assert compare(spec) == "adjusted"


# -- through HTTP -----------------------------------------------------------------------------
def test_http_3d_two_fixed_points_and_ill_conditioned_datum():
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings
    from tests.api import strict_json

    client = TestClient(create_app(Settings()))
    spec = json.loads((DATA / "network_3d_two_fixed_points.json").read_text())
    ref = Reference(spec).adjust()
    r = client.post("/v1/adjust/network", json=spec)
    assert r.status_code == 200
    doc = strict_json(r)
    assert doc["gauge"] is None
    assert doc["variance_factor"]["redundancy"] == ref["redundancy"] == 14
    assert doc["variance_factor"]["estimate"] == pytest.approx(ref["sigma0_squared"], rel=1e-8)
    C = doc["points"][2]
    assert C["name"] == "C"
    np.testing.assert_allclose(C["coordinates"], ref["coordinates"][2], atol=1e-7)
    np.testing.assert_allclose(C["covariance"], ref["covariance"][2], rtol=1e-6, atol=1e-12)

    r = client.post("/v1/adjust/network", json=_vertical_pair(1e-3))
    assert r.status_code == 422
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = strict_json(r)
    assert doc["code"] == "degenerate_configuration"
    assert doc["detail"].startswith("ill-conditioned datum")
    assert "condition number" in doc["detail"]
    assert doc["condition_number"] > 1e6 and doc["freedoms"] == ["rotation about z"]
    assert doc["errors"][0]["path"] == "points"


def test_a_freedom_of_the_linearisation_only_is_moved_along_the_solutions():
    """3D free triangle, three slope distances and one horizontal distance, no redundancy:
    the rotation about the horizontal line of the distance keeps it to first order only, so
    the exact rotation of the minimum-norm move left the solutions (Ω 4.2e-8 instead of 0,
    heights off by 9e-6 m); the fit and the move are alternated to the minimum-norm
    solution."""
    spec = _regression("linearised_freedom")
    res = adjust_network(spec)
    assert res.gauge.defect == 5 and res.variance_factor.redundancy == 0
    assert res.variance_factor.omega < 1e-16
    assert compare(spec) == "adjusted"


def test_sparse_selected_inverse_where_the_factor_drops_exact_zeros():
    """A free 3D network whose SuperLU factor drops exact zeros of L: the pattern is not closed
    under elimination, so the selected inverse falls back to the simplicial factor (the
    Takahashi recurrences on the open pattern gave covariances 2.5× off)."""
    spec = simulate(dim=3, n=3, n_fixed=0, types=["distance", "height_difference",
                                                   "slope_distance", "direction", "angle",
                                                   "coordinates", "gnss_baseline"],
                    density=0.5, n_sets=1, datum="all", solver="sparse", unit="rad",
                    seed=1)[0]
    assert compare(spec) == "adjusted"
