"""Run every benchmark module and write `reports/bench.json`.

Each `benchmarks/bench_<area>.py` exposes `run() -> dict`; a figure is always reported beside a
baseline measured in the same run, with their ratio. `python -m benchmarks [area ...]` runs a
subset and merges it into the existing file.
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import sys
import time
import traceback
from pathlib import Path

OUT = Path("reports/bench.json")


def main(argv: list[str]) -> int:
    names = sorted(p.stem for p in Path(__file__).parent.glob("bench_*.py"))
    wanted = [f"bench_{a}" if not a.startswith("bench_") else a for a in argv] or names
    results = json.loads(OUT.read_text()) if argv and OUT.exists() else {}
    results["machine"] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    failed = []
    for name in wanted:
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        start = time.perf_counter()
        try:
            module = importlib.import_module(f"benchmarks.{name}")
            results[name.removeprefix("bench_")] = module.run()
        except Exception:
            traceback.print_exc()
            failed.append(name)
            results[name.removeprefix("bench_")] = {"error": traceback.format_exc(limit=3)}
        print(f"[bench] {name}: {time.perf_counter() - start:.1f} s", file=sys.stderr)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    print(json.dumps(results, indent=2, sort_keys=True))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
