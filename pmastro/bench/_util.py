"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import datetime
import os
import platform
import time

import jax
import numpy as np


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"jax {jax.__version__}, x64={jax.config.jax_enable_x64}, "
            f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, load avg {load:.2f}, "
            f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")


def time_call(fn, *args, repeats: int = 5, min_time: float = 0.05):
    """Median wall seconds per call of an already-compiled ``fn`` (compile time excluded)."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        n = 0
        t0 = time.perf_counter()
        while True:
            jax.block_until_ready(fn(*args))
            n += 1
            dt = time.perf_counter() - t0
            if dt >= min_time:
                break
        times.append(dt / n)
    return float(np.median(times))


def markdown_table(header: list[str], rows: list[list]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(out)
