"""Imported by the workers' fork server (app/workers.py) after the app: the app a worker
serves, built once for the settings of the environment, so that every worker forked from the
server (replacements after a kill included) starts with it built. The fork server stays
single-threaded: the app's event loop thread starts in each worker, at its first request.
The sparse solver's compiled kernels are warmed up here too (app/warmup.py), so that no
worker pays for them on its first network."""

from . import warmup
from .batch import transport
from .settings import Settings
from .workers import worker_settings

transport(worker_settings(Settings.from_env()))
if warmup.enabled():      # numba's sparse kernels loaded once here, inherited by every worker
    warmup.warm_up()
