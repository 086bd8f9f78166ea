"""Shared helpers of the benchmark scripts: timing with warm-up, peak memory, JSON/table output.

Each measured configuration runs in a fresh subprocess (``python -m experiments.<bench> --one
...``), so its compile time and peak resident memory are its own.
"""
from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time


def machine_info() -> dict:
    import jax

    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((l.split(":", 1)[1].strip() for l in f if l.startswith("model name")), "")
    except OSError:
        pass
    return {"cpu": cpu or platform.processor(), "cores": os.cpu_count(), "python": platform.python_version(),
            "jax": jax.__version__, "backend": jax.default_backend(), "platform": platform.platform()}


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_fn(fn, *args, repeats: int = 5):
    """(compile_and_first_call_s, median_s, all_s): ``fn`` must return arrays (blocked on)."""
    import jax

    t0 = time.perf_counter()
    out = fn(*args)
    jax.block_until_ready(out)
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(*args)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times), times


def run_isolated(module: str, args: list[str], timeout: int = 900) -> dict:
    """Run ``python -m module --one ARGS`` and parse the JSON line it prints last."""
    cmd = [sys.executable, "-m", module, "--one", *args]
    env = dict(os.environ, ACDZERO_JAX_CACHE="0")  # honest compile times: no persistent cache
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def print_table(rows: list[dict], columns: list[tuple[str, str, str]]):
    """columns: (key, header, format)."""
    print("  ".join(f"{h:>{max(len(h), 10)}}" for _, h, _ in columns))
    for r in rows:
        print("  ".join(f"{format(r[k], f):>{max(len(h), 10)}}" if k in r else f"{'-':>{max(len(h), 10)}}"
                        for k, h, f in columns))


def write_json(path: str | None, payload: dict):
    if path:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(path, "w") as f:
            json.dump(payload, f, indent=1)
        print(f"wrote {path}")
