"""Imported first by the workers' fork server (app/workers.py), before numpy: one BLAS thread
per worker, since the pool runs one computation per core."""

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
