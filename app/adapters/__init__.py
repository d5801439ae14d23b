"""Adapters: one function per request type, from the validated request model (``schemas``) to
the engine's input — an ``engine.problem.Problem`` for every estimation that goes through the
one dispatcher (``app.estimation.run``), else the engine's typed arguments. Field errors raised
here carry the request path (``InvalidInput(path=…)``), so that the RFC 9457 document points
into the body. Routers call these and keep only the operation, its examples and its docs."""
