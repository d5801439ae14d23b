"""The response document of ``POST /v1/adjust/network`` (``schemas.network.NetworkResponse``)
from a ``NetworkResult``: points with their ellipses, orientations, relative pairs, the datum,
one entry per request observation (removed ones too, with data snooping), the self-diagnosis
and what surveyors read; rows or columns (``options.layout``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from engine.network import ErrorEllipses, NetworkResult
from engine.network.approximate import approximate_coordinates
from engine.network.observations import axis_names
from engine.network.parser import parse
from engine.network.problem import NetworkProblem
from engine.network.reading import Confidence
from engine.network.request_input import network_input
from schemas.network import CoordinateObservation, GnssBaseline, NetworkRequest

from .. import serialize
from ..adapters.network import POINT_KEYS, group_of_observations
from ..problems import json_safe


def _ellipses(e: ErrorEllipses | None, dimension: int, conf: Confidence | None = None
              ) -> list[dict[str, Any] | None]:
    """Per entry: the 2D ``ellipse`` or the 3D ``ellipsoid`` object (None in 1D), with the
    ``confidence`` region of probability ``conf.probability`` (semi-axes scaled by √χ²_d(p),
    the empirical ones by √(d·F_{d,R}(p)))."""
    if e is None:
        return []
    semi = serialize.column(e.semi_axes)
    semi_emp = (serialize.column(e.semi_axes_empirical) if e.semi_axes_empirical is not None
                else [None] * len(semi))
    k = ke = None
    if conf is not None:
        k = conf.scale[dimension]
        ke = None if conf.scale_empirical is None else conf.scale_empirical[dimension]
        c_semi = serialize.column(np.asarray(e.semi_axes) * k)
        c_emp = (serialize.column(np.asarray(e.semi_axes_empirical) * ke)
                 if e.semi_axes_empirical is not None and ke is not None
                 else [None] * len(semi))
    if dimension == 2:
        azimuth = serialize.column(e.azimuth)
        out = [{"semi_major": s[0], "semi_minor": s[1], "azimuth": a,
                "semi_major_empirical": None if se is None else se[0],
                "semi_minor_empirical": None if se is None else se[1]}
               for s, a, se in zip(semi, azimuth, semi_emp, strict=True)]
        if conf is not None:
            for entry, cs, ce in zip(out, c_semi, c_emp, strict=True):
                entry["confidence"] = {
                    "probability": conf.probability, "scale": k, "semi_major": cs[0],
                    "semi_minor": cs[1], "scale_empirical": ke,
                    "semi_major_empirical": None if ce is None else ce[0],
                    "semi_minor_empirical": None if ce is None else ce[1]}
        return out
    axes = serialize.column(np.swapaxes(np.asarray(e.axes), 1, 2))    # columns → rows
    out = [{"semi_axes": s, "axes": ax, "semi_axes_empirical": se}
           for s, ax, se in zip(semi, axes, semi_emp, strict=True)]
    if conf is not None:
        for entry, cs, ce in zip(out, c_semi, c_emp, strict=True):
            entry["confidence"] = {"probability": conf.probability, "scale": k,
                                   "semi_axes": cs, "scale_empirical": ke,
                                   "semi_axes_empirical": ce}
    return out


def _shape_key(dimension: int) -> str | None:
    return {2: "ellipse", 3: "ellipsoid"}.get(dimension)


def points_json(r: NetworkResult) -> list[dict[str, Any]]:
    n = len(r.point_names)
    cov_emp = (serialize.column(r.covariance_empirical) if r.covariance_empirical is not None
               else [None] * n)
    std_emp = (serialize.column(r.std_empirical) if r.std_empirical is not None
               else [None] * n)
    axes = axis_names(r.dimension)
    fixed = [f[0] if all(f) or not any(f) else [a for a, x in zip(axes, f, strict=True) if x]
             for f in np.asarray(r.point_fixed, dtype=bool).tolist()]
    out = [{"name": name, "fixed": f, "coordinates": c, "std": s, "std_empirical": se,
            "covariance": cv, "covariance_empirical": ce}
           for name, f, c, s, se, cv, ce in zip(
               r.point_names, fixed,
               serialize.column(r.coordinates), serialize.column(r.std), std_emp,
               serialize.column(r.covariance), cov_emp, strict=True)]
    conf = r.reading.get("confidence")
    key = _shape_key(r.dimension)
    if key is not None:
        for entry, shape in zip(out, _ellipses(r.ellipses, r.dimension, conf), strict=True):
            entry[key] = shape
    if r.horizontal_ellipses is not None:
        for entry, shape in zip(out, _ellipses(r.horizontal_ellipses, 2, conf), strict=True):
            entry["horizontal_ellipse"] = shape
    if r.mean_position_error is not None:
        mpe = serialize.column(r.mean_position_error)
        mpe_e = (serialize.column(r.mean_position_error_empirical)
                 if r.mean_position_error_empirical is not None else [None] * n)
        for entry, m, me in zip(out, mpe, mpe_e, strict=True):
            entry["mean_position_error"] = m
            entry["mean_position_error_empirical"] = me
    return out


def _with_approximate(points: list[dict[str, Any]], r: NetworkResult) -> list[dict[str, Any]]:
    """Per point where the start came from: ``approximate`` given | computed (with the
    computed ``approximate_coordinates``, engine.network.approximate)."""
    for entry in points:
        start = r.approximate.get(entry["name"])
        entry["approximate"] = "given" if start is None else "computed"
        if start is not None:
            entry["approximate_coordinates"] = json_safe(start)
    return points


def reading_json(r: NetworkResult) -> dict[str, Any]:
    """The summary's additions of what surveyors read: m0′/m0 per type, the largest
    decrease of m0 on eliminating one observation, the mean position errors (max, mean)."""
    rd = r.reading
    by_type = {k: {"m0_prime_over_m0": v["m0_prime_over_m0"], "count": v["count"],
                   "redundancy": v["redundancy"]} for k, v in rd.get("m0_by_type", {}).items()}
    free = np.flatnonzero(np.any(~np.asarray(r.point_fixed, dtype=bool), axis=1))
    mpe = None
    if r.mean_position_error is not None and free.size:
        m = np.asarray(r.mean_position_error)[free]
        at = int(free[int(np.argmax(m))])
        me = (np.asarray(r.mean_position_error_empirical)[free]
              if r.mean_position_error_empirical is not None else None)
        mpe = {"max": float(m.max()), "max_at": r.point_names[at], "mean": float(m.mean()),
               "max_empirical": None if me is None else float(me.max()),
               "mean_empirical": None if me is None else float(me.mean())}
    return {"m0_by_type": json_safe(by_type),
            "largest_m0_decrease": json_safe(rd.get("largest_m0_decrease")),
            "mean_position_error": mpe}


def _orientations(r: NetworkResult) -> list[dict[str, Any]]:
    n = len(r.set_names)
    emp = (serialize.column(r.orientation_std_empirical)
           if r.orientation_std_empirical is not None else [None] * n)
    return [{"set": s, "station": st, "value": v, "std": sd, "std_empirical": se}
            for s, st, v, sd, se in zip(r.set_names, r.set_stations,
                                        serialize.column(r.orientation),
                                        serialize.column(r.orientation_std), emp, strict=True)]


def relative_json(r: NetworkResult) -> list[dict[str, Any]]:
    n = len(r.relative_pairs)
    if n == 0:
        return []
    emp = (serialize.column(r.relative_covariance_empirical)
           if r.relative_covariance_empirical is not None else [None] * n)
    out = [{"from": a, "to": b, "difference": d, "covariance": c, "covariance_empirical": ce}
           for (a, b), d, c, ce in zip(r.relative_pairs,
                                       serialize.column(r.relative_difference),
                                       serialize.column(r.relative_covariance), emp,
                                       strict=True)]
    key = _shape_key(r.dimension)
    if key is not None:
        for entry, shape in zip(out, _ellipses(r.relative_ellipses, r.dimension,
                                               r.reading.get("confidence")), strict=True):
            entry[key] = shape
    return out


def _per_observation(values: np.ndarray, offsets: np.ndarray, scalar: bool) -> list:
    flat = serialize.column(values)
    if scalar:
        return flat
    return [flat[a] if b - a == 1 else flat[a:b]
            for a, b in zip(offsets[:-1].tolist(), offsets[1:].tolist(), strict=True)]


def observation_identity(o: Any) -> dict[str, Any]:
    """An observation's entry in an answer before its numbers: type, point names (``from``
    for ``from_``; ``points`` for a coordinates observation of several points) and the set
    of a direction (its station when the request names none)."""
    entry: dict[str, Any] = {"type": o.type}
    for key in POINT_KEYS[o.type]:
        entry["from" if key == "from_" else key] = getattr(o, key)
    if o.type == "coordinates" and o.points is not None:
        del entry["point"]
        entry["points"] = list(o.points)
    if o.type == "direction" and o.set is None:
        entry["set"] = o.station
    return entry


def _observations(req: NetworkRequest, r: NetworkResult, kept: np.ndarray | None = None,
                  misclosures: dict[int, np.ndarray] | None = None) -> list[dict[str, Any]]:
    """One entry per request observation. With data snooping (``kept``: the original numbers
    of ``r``'s observations) every entry says whether it was removed; a removed one has its
    request value, std and the ``fitted`` value the final estimate predicts (observed +
    ``misclosures[g]``; null if not predicted)."""
    offsets = np.asarray(r.observation_offsets)
    scalar = bool(np.array_equal(offsets, np.arange(len(offsets))))
    observed = _per_observation(r.observed, offsets, scalar)
    fitted = _per_observation(r.fitted, offsets, scalar)
    std = _per_observation(r.observation_std, offsets, scalar)
    rows = list(zip(observed, fitted, std, strict=True))
    row_red = (None if r.row_redundancy is None else
               _per_observation(r.row_redundancy, offsets, scalar))
    in_entry = {g for c in req.correlated or [] if len(c.observations) > 1
                for g in c.observations}
    position = {int(g): k for k, g in enumerate(np.arange(len(rows)) if kept is None
                                               else np.asarray(kept))}
    out = []
    group_of = group_of_observations(req)
    for g, o in enumerate(req.observations):
        entry = observation_identity(o)
        if group_of is not None:
            entry["group"] = group_of[g]
        if g in position:
            ob, f, s = rows[position[g]]
            entry.update(observed=ob, fitted=f, std=s)
            if row_red is not None and (isinstance(ob, list) or g in in_entry):
                entry["row_redundancy_number"] = row_red[position[g]]
        else:
            entry.update(_removed_entry(req, o, (misclosures or {}).get(g)))
        if kept is not None:
            entry["removed"] = g not in position
        out.append(entry)
    return out




def _removed_entry(req: NetworkRequest, o: Any, w: np.ndarray | None) -> dict[str, Any]:
    """observed (the request's value), fitted = observed + w, std (request or std model)."""
    value = np.atleast_1d(np.asarray(o.value, dtype=float))
    fitted = None if w is None else serialize.column(value + np.asarray(w, dtype=float))
    if isinstance(o, CoordinateObservation | GnssBaseline):
        std = (o.std if o.std is not None else
               serialize.column(np.sqrt(np.diag(np.asarray(o.covariance, dtype=float)))))
        return {"observed": value.tolist(), "fitted": fitted, "std": list(std)}
    return {"observed": float(value[0]), "fitted": None if fitted is None else fitted[0],
            "std": _scalar_std(req, o)}


def _scalar_std(req: NetworkRequest, o: Any) -> float | None:
    """The a priori std of a removed scalar observation: its own, else its std model (from a
    one-observation parse of the request, so the model's rules apply unchanged)."""
    if o.std is not None:
        return float(o.std)
    full, _ = approximate_coordinates(req)  # the std model's distances need coordinates
    one = network_input(req.model_copy(update={"observations": [o], "correlated": None}))
    model = parse(one.with_coordinates(full.points.coordinates))
    unit = model.unit if model.row_angular[0] else 1.0
    return float(np.sqrt(model.blocks[0].cov[0, 0, 0]) / unit)


def _gauge(r: NetworkResult) -> dict[str, Any] | None:
    g = r.gauge
    if g is None:
        return None
    return {"defect": int(g.defect), "freedoms": list(g.freedoms), "method": g.method,
            "datum_points": list(g.datum_points)}


def _observation_columns(req: NetworkRequest, r: NetworkResult) -> dict[str, Any]:
    """``_observations`` (without data snooping) in ``layout: columns``
    (``serialize.columns_object``), built from the request and the engine's arrays without a
    row per observation: scalar observations' observed / fitted values and stds as numpy
    arrays; ``std`` to ``serialize.COLUMN_DIGITS`` significant digits (an a priori standard
    deviation, like the diagnostics), observed and fitted at full precision."""
    obs = req.observations
    n = len(obs)
    types = [o.type for o in obs]
    cols: dict[str, Any] = {"type": types}
    present: dict[str, list[bool]] = {}
    for key, name in (("from_", "from"), ("to", "to"), ("station", "station"),
                      ("set", "set"), ("point", "point")):
        has = [key in POINT_KEYS[t] for t in types]
        if not any(has):
            continue
        values = [getattr(o, key) if h else None for o, h in zip(obs, has, strict=True)]
        if key == "set":
            values = [(o.station if v is None else v) if h else None
                      for o, v, h in zip(obs, values, has, strict=True)]
        if key == "point":
            has = [h and o.points is None for o, h in zip(obs, has, strict=True)]
            values = [v if h else None for v, h in zip(values, has, strict=True)]
        cols[name], present[name] = values, has
    many = [t == "coordinates" and o.points is not None for o, t in zip(obs, types,
                                                                        strict=True)]
    if any(many):
        cols["points"] = [list(o.points) if m else None for o, m in zip(obs, many,
                                                                          strict=True)]
        present["points"] = many
    group_of = group_of_observations(req)
    if group_of is not None:
        cols["group"] = np.asarray(group_of, dtype=np.int64)
    offsets = np.asarray(r.observation_offsets)
    if np.array_equal(offsets, np.arange(len(offsets))):
        cols["observed"] = np.asarray(r.observed, dtype=float)
        cols["fitted"] = np.asarray(r.fitted, dtype=float)
        cols["std"] = serialize.significant(r.observation_std)
    else:
        cols["observed"] = _per_observation(r.observed, offsets, False)
        cols["fitted"] = _per_observation(r.fitted, offsets, False)
        cols["std"] = _per_observation(serialize.significant(r.observation_std), offsets,
                                       False)
    if r.row_redundancy is not None:        # as in ``_observations``: groups of several rows
        in_entry = {g for c in req.correlated or [] if len(c.observations) > 1
                    for g in c.observations}
        per = _per_observation(r.row_redundancy, offsets,
                               bool(np.array_equal(offsets, np.arange(len(offsets)))))
        has = [isinstance(v, list) or g in in_entry for g, v in enumerate(per)]
        if any(has):
            cols["row_redundancy_number"] = [v if h else None
                                            for v, h in zip(per, has, strict=True)]
            present["row_redundancy_number"] = has
    absent = [k for k, h in present.items() if not all(h)]
    return serialize.columns_object(cols, n, absent)


def _derive_fitted(observations: dict[str, Any], diagnostics: Any) -> None:
    """``fitted`` left out of a columns ``observations`` object (named in ``derived``) when
    it is observed + the diagnostics' ``residual`` (every group one scalar observation, all
    listed, in order) to 10⁻⁶ of the residual sent (angles: the engine wraps the fitted value
    near the observed one, so the sum holds there too)."""
    fitted = observations.get("fitted")
    observed = observations.get("observed")
    if not (isinstance(diagnostics, dict) and isinstance(fitted, np.ndarray)
            and isinstance(observed, np.ndarray)
            and {"group", "indices"} <= set(diagnostics.get("derived", {}))
            and isinstance(diagnostics.get("residual"), np.ndarray)):
        return
    v = diagnostics["residual"]
    if v.shape != fitted.shape:
        return
    with np.errstate(invalid="ignore"):
        gap = np.abs(observed + v - fitted)
        ok = (np.isnan(gap) & np.isnan(fitted)) | (
            gap <= 1e-6 * np.abs(v) + 8 * np.finfo(float).eps * np.abs(fitted))
    if ok.all():
        del observations["fitted"]
        observations["derived"]["fitted"] = "observed + residual (diagnostics)"


def _self_diagnosis(r: NetworkResult, which: str = "all",
                    layout: str = "rows") -> dict[str, Any]:
    """Diagnostics, variance factor, summary, convergence and test levels, serialised by
    the pieces of ``app.serialize.estimation`` as for every estimation endpoint (the network's
    unknowns and coordinates are reported per point instead of as a parameter vector);
    ``which`` / ``layout``: ``options.diagnostics`` / ``options.layout``."""
    return {"diagnostics": serialize.diagnostics(r.diagnostics, which, layout),
            "variance_factor": serialize.variance_factor(r.variance_factor),
            "summary": {**serialize.summary(r.summary), **reading_json(r)},
            "test_levels": serialize.test_levels(r.diagnostics),
            "convergence": serialize.convergence(r.convergence)}


def network_document(req: NetworkRequest, r: NetworkResult, kept: np.ndarray | None = None,
                     misclosures: dict[int, np.ndarray] | None = None, which: str = "all",
                     layout: str = "rows") -> dict[str, Any]:
    """The response document of ``POST /v1/adjust/network`` (schemas.network.NetworkResponse).
    Built with the cyclic GC paused (10⁵ small containers, as ``serialize.diagnostics``).
    ``kept``/``misclosures``: data snooping (``_observations``; its diagnostics stay rows,
    shaped by the caller after the renumbering). ``which`` / ``layout``:
    ``options.diagnostics`` / ``options.layout`` (columns: ``points``, ``observations`` and
    ``diagnostics`` as columns objects)."""
    columns = layout == "columns"
    with serialize.gc_paused():
        points = _with_approximate(points_json(r), r)
        if kept is not None:
            observations: Any = _observations(req, r, kept, misclosures)
            if columns:
                observations = serialize.record_columns(observations)
            diagnosis = _self_diagnosis(r)
        else:
            observations = (_observation_columns(req, r) if columns else
                            _observations(req, r))
            diagnosis = _self_diagnosis(r, which, layout)
        if columns:
            points = serialize.record_columns(points)
            _derive_fitted(observations, diagnosis["diagnostics"])
        return {"dimension": r.dimension, "angle_unit": r.angle_unit, "points": points,
                "orientations": _orientations(r), "relative": relative_json(r),
                "gauge": _gauge(r), "observations": observations,
                **diagnosis, "solver": json_safe(r.solver)}



def document_for(req: NetworkRequest, problem: NetworkProblem
                 ) -> Callable[[NetworkResult], dict[str, Any]]:
    """The ``document`` of ``app.estimation.run`` for a network: with data snooping every
    observation of ``req`` is listed, a removed one with its misclosure against the final
    estimate (``problem.observation_misclosures``), and the diagnostics stay rows (the
    dispatcher renumbers and shapes them, ``shape_diagnostics``); else in the shape
    ``options.diagnostics`` / ``options.layout`` ask."""
    o = req.options
    which = "all" if o is None else o.diagnostics
    layout = "rows" if o is None else o.layout

    def document(r: NetworkResult) -> dict[str, Any]:
        if o is not None and o.outliers == "snooping":
            kept = (np.arange(len(req.observations)) if r.observation_ids is None
                    else r.observation_ids)
            return network_document(req, r, kept, problem.observation_misclosures(),
                                    layout=layout)
        return network_document(req, r, which=which, layout=layout)
    return document


def shape_diagnostics(doc: dict[str, Any], which: str, layout: str) -> dict[str, Any]:
    """The diagnostics rows of ``doc`` (data snooping's, renumbered) reduced to ``which`` and
    laid out as ``layout``; the network answer's top level has no ``fitted`` or ``residuals``
    to compact (``serialize.compact_answer``)."""
    rows = doc.get("diagnostics")
    if isinstance(rows, list) and not (which == "all" and layout == "rows"):
        doc["diagnostics"] = serialize.shaped_rows(rows, which, layout, doc.get("test_levels"))
    return doc
