"""Run every benchmark in bench/ and print their figures (``make bench``).

Each benchmark runs in its own process, exactly as it runs alone
(``.venv/bin/python bench/<name>.py [arguments]``), with the arguments of ARGUMENTS (sizes that
keep the whole run within minutes; the benchmark's own defaults are larger for some) or none.
A file without a ``__main__`` block (a helper module such as network_generator.py) is not run.
The load average is printed before each benchmark: the figures depend on it.

Run: .venv/bin/python bench/run_all.py [name ...]   (default: all; names without ``.py``)"""

import os
import subprocess
import sys
import time
from pathlib import Path

here = Path(__file__).resolve().parent
ARGUMENTS = {
    "load_soak.py": ["--seconds", "10"],            # its short run (alone it defaults to 60 s)
    "network_scale.py": ["1000", "10000"],
    "lsm_vs_opencv.py": ["21", "51", "101"],
    "relative_pose_vs_opencv.py": ["2", "5", "20", "100"],
    "batch_executors.py": ["200", "1000"],
}


def scripts(names: list[str]) -> list[Path]:
    found = [p for p in sorted(here.glob("*.py"))
             if p.name != "run_all.py" and "__main__" in p.read_text(encoding="utf-8")]
    if names:
        wanted = {n if n.endswith(".py") else n + ".py" for n in names}
        unknown = wanted - {p.name for p in found}
        if unknown:
            raise SystemExit(f"no benchmark {', '.join(sorted(unknown))} in {here}")
        found = [p for p in found if p.name in wanted]
    return found


def main(names: list[str]) -> int:
    failed = []
    for script in scripts(names):
        args = ARGUMENTS.get(script.name, [])
        print(f"== {script.name} {' '.join(args)}  (load average "
              f"{os.getloadavg()[0]:.2f}, {time.strftime('%H:%M UTC', time.gmtime())})",
              flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run([sys.executable, str(script), *args], cwd=here.parent).returncode
        print(f"   ({time.perf_counter() - t0:.0f} s{'' if rc == 0 else f', exit {rc}'})",
              flush=True)
        if rc != 0:
            failed.append(script.name)
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
