"""The long fuzz run (``make fuzz``): schemathesis against a live uvicorn server with its
supervised workers, over every operation of /openapi.json, schema-valid and schema-violating
bodies alike, until at least ``--requests`` requests (default 20,000) have been sent; a
/v1/health check follows every operation. Counts statuses; a server error is any 5xx other
than the limits' 503s (``compute_timeout``, ``overloaded``, ``worker_lost``). Prints the
figures and the first server errors; the exit status is 1 when there were any.

    .venv/bin/python bench/fuzz_openapi.py [--requests 20000] [--seed 15] [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

import httpx
import schemathesis
from hypothesis import HealthCheck, Phase, given, seed, settings
from schemathesis import GenerationMode

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.serving import served

ROOT = Path(__file__).resolve().parent.parent
LIMIT_CODES = {"compute_timeout", "overloaded", "worker_lost"}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--requests", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--seconds", type=float, default=None,
                    help="stop after this long even below --requests (prints what it sent)")
    args = ap.parse_args()
    env = {**os.environ, "BAARDA_MAX_SECONDS": "5", "BAARDA_MAX_BODY_BYTES": str(2 << 20),
           "BAARDA_MAX_MONTE_CARLO_SAMPLES": "200"}
    statuses: Counter = Counter()
    failures: list[str] = []
    sent = 0
    start = time.monotonic()
    with served(env) as (url, _):
        schema = schemathesis.openapi.from_url(url + "/openapi.json")
        operations = [op.ok() for op in schema.get_all_operations()]
        modes = (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
        per = max(1, args.requests // (len(operations) * len(modes)) + 1)
        round_ = 0
        stop = None if args.seconds is None else time.monotonic() + args.seconds
        while sent < args.requests and (stop is None or time.monotonic() < stop):
            for op in operations:
                if sent >= args.requests or (stop is not None and time.monotonic() > stop):
                    break
                for mode in modes:
                    @seed(args.seed + round_)
                    @settings(max_examples=per, deadline=None, database=None,
                              suppress_health_check=list(HealthCheck),
                              phases=[Phase.explicit, Phase.generate])
                    @given(case=op.as_strategy(generation_mode=mode))
                    def run(case) -> None:
                        nonlocal sent
                        try:
                            r = case.call(timeout=60)
                        except Exception as exc:              # a transport failure
                            statuses[type(exc).__name__] += 1
                            failures.append(f"{case.operation.path}: {exc!r}")
                            sent += 1
                            return
                        sent += 1
                        statuses[r.status_code] += 1
                        if r.status_code >= 500:
                            try:
                                code = json.loads(r.content).get("code")
                            except ValueError:
                                code = None
                            if r.status_code != 503 or code not in LIMIT_CODES:
                                failures.append(f"{case.operation.path} -> {r.status_code}: "
                                                f"{str(case.body)[:300]}\n{r.text[:300]}")
                                print("server error:", failures[-1], flush=True)

                    try:
                        run()
                    except Exception as exc:  # e.g. no schema-violating case exists
                        if type(exc).__name__ not in ("Unsatisfiable", "FailedHealthCheck"):
                            raise
                    if httpx.get(url + "/v1/health", timeout=30).status_code != 200:
                        failures.append(f"health failed after {op.path}")
                print(f"  {sent} sent, {len(failures)} server errors, "
                      f"{time.monotonic() - start:.0f} s, after {op.path}; statuses "
                      f"{dict(sorted(statuses.items(), key=str))}", flush=True)
            round_ += 1
    elapsed = time.monotonic() - start
    print(f"fuzz: {sent} requests over {len(operations)} operations in {elapsed:.0f} s "
          f"({sent / elapsed:.0f} req/s); statuses {dict(sorted(statuses.items(), key=str))}; "
          f"server errors: {len(failures)}")
    for f in failures[:10]:
        print("  ", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
