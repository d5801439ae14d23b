"""The answer of model selection (``schemas.compare.CompareResponse``): per criterion the
ranking, differences, Akaike weights and the preferred candidate; per candidate its scores,
or its error."""

from __future__ import annotations

from engine.model_selection import Comparison

from ..problems import json_safe

CRITERIA_TEXT = {
    "aic": "AIC = −2 ln L + 2k (points: Kanatani's G-AIC plus the likelihood constant "
           "N ln 2π + ln det Σ, k = U + d·I)",
    "aicc": "AICc = AIC + 2k(k+1)/(N−k−1) (null for N − k − 1 ≤ 0)",
    "bic": "BIC = −2 ln L + k ln N",
    "geometric_aic": "Kanatani's G-AIC = Ω + 2(d·I + U), d the dimension of the model manifold",
    "geometric_mdl": "Kanatani's G-MDL = Ω + (d·I + U) ln(L/ε)², L = parameter_range, ε² the "
                     "mean coordinate variance",
    "description_length": "bits, Förstner (1.50) without outliers: each parameter over the range R "
                          "to σ/√n, the observations (points: foot on the model and normal "
                          "offset) to the resolution ε; a difference ΔΦ is a likelihood ratio "
                          "2^ΔΦ",
}



def comparison_document(comparison: Comparison, done, rows, docs, criteria, include: bool
                        ) -> dict:
    """The comparison (scores, rankings) with a row per candidate (its estimate when
    ``include``) as the response document (``schemas.compare.CompareResponse``)."""
    by_name = {s.name: s for s in comparison.scores}
    for (i, name, _res), doc in zip(done, docs, strict=True):
        s = by_name[name]
        rows[i].update(
            parameters=doc["parameters"], variance_factor=doc["variance_factor"],
            verdict=doc["summary"]["verdict"], n_parameters=s.n_parameters,
            n_latent=s.n_latent, k=s.k, omega=s.omega,
            likelihood_variance_factor=s.variance_factor, log_likelihood=s.log_likelihood,
            criteria={c: s.criteria.get(c) for c in criteria},
            estimation=doc if include else None)
    rankings = {c: {"criterion": r.criterion, "order": r.order, "values": r.values,
                    "differences": r.differences, "weights": r.weights,
                    "preferred": r.preferred} for c, r in comparison.rankings.items()}
    return json_safe({
        "kind": comparison.kind, "variance": comparison.variance,
        "variance_source": comparison.variance_source,
        "n_observations": comparison.scores[0].n_observations,
        "parameter_range": comparison.parameter_range, "resolution": comparison.resolution,
        "criteria": {c: CRITERIA_TEXT[c] for c in criteria},
        "preferred": {c: r["preferred"] for c, r in rankings.items()},
        "rankings": rankings, "candidates": rows})
