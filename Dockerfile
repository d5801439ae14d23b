FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /srv/baarda

COPY pyproject.toml README.md LICENSE constraints.txt ./
COPY app ./app
COPY engine ./engine
COPY schemas ./schemas
COPY baarda ./baarda
# the versions the tests passed with
RUN pip install -c constraints.txt . \
    && useradd --create-home --uid 10001 baarda

USER baarda
# compile the sparse network solver's numba kernels at image build (app/warmup.py, the same step
# as `make run`'s install): numba keeps them in a cache directory the service's user can write
# (numba falls back from an unwritable __pycache__ to another directory, where the cache would
# miss), so the first sparse network a container answers loads them instead of compiling (a
# container on a CPU other than the build machine's recompiles once, in the start-up warm-up)
ENV NUMBA_CACHE_DIR=/home/baarda/.cache/numba
RUN python -m app.warmup
EXPOSE 8000
CMD ["uvicorn", "app.main:app", "--host", "0.0.0.0", "--port", "8000"]
