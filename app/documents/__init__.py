"""Serialisation: engine results → the JSON documents of the responses (``schemas``). The
estimation skeleton (parameters, covariances, variance factor, diagnostics in rows or
columns, strategy sections) is ``app.serialize``; the modules here add what particular
results carry (a point model's geometry, a design, a Monte Carlo report)."""
