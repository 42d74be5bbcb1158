"""Benchmarks: `make bench` runs every `bench_*.py` module's `run()` into reports/bench.json."""
