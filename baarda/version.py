"""The version of baarda: the one place it is written (pyproject.toml reads it, the service
reports it in ``/openapi.json`` and ``GET /v1/version``, the command line in ``--version``).
docs/api-conventions.md says what a minor version may change; CHANGELOG.md lists it."""

__version__ = "0.3.0"
