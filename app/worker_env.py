"""Imported first by the workers' fork server (app/workers.py), before numpy: the BLAS thread
count of the workers (``BAARDA_BLAS_THREADS``, default 1: the pool runs one computation per
core) in the environment the BLAS libraries read when they load; ``limit_blas`` sets it in a
process whose BLAS is loaded already (threadpoolctl)."""

import os

BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

for _name in BLAS_VARIABLES:
    os.environ.setdefault(_name, os.environ.get("BAARDA_BLAS_THREADS", "").strip() or "1")


def limit_blas(threads: int) -> None:
    """``threads`` BLAS threads in this process from now on (numpy loaded or not)."""
    for name in BLAS_VARIABLES:
        os.environ[name] = str(threads)
    from threadpoolctl import threadpool_limits

    threadpool_limits(threads, user_api="blas")
