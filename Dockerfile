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
# the versions the tests passed with; numba caches its compiled kernels in the user's home
RUN pip install -c constraints.txt . \
    && useradd --create-home --uid 10001 baarda

USER baarda
EXPOSE 8000
CMD ["uvicorn", "app.main:app", "--host", "0.0.0.0", "--port", "8000"]
