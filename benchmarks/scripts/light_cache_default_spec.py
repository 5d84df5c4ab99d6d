"""The light cache's build on the built-in default spec (an analytic Gaussian shell, a 64^3
cache, float32), by corner marches and from one bundle of rays: seconds of the first call of the
render's jitted ``prepare`` (compilation included) and of a second one.

    python benchmarks/scripts/light_cache_default_spec.py   # alternates the builds, 2 rounds

Each round runs in a fresh process (compilation caches are per process).
"""

import subprocess
import sys

CHILD = """
import sys, time, jax
from pmastro import spec as S
from pmastro.integrators import _deterministic as D
from pmastro.render import _prepare
D.CACHE_BUNDLE = sys.argv[1]
job = S.parse(S.DEFAULT_SPEC, path="<built-in default>")
t0 = time.perf_counter(); jax.block_until_ready(_prepare(job.integrator, job.scene))
t1 = time.perf_counter(); jax.block_until_ready(_prepare(job.integrator, job.scene))
t2 = time.perf_counter()
print(f"| {sys.argv[1]} | {t1 - t0:.2f} | {t2 - t1:.3f} |")
"""


def main():
    print("| build | first call s (compile included) | second call s |\n|---|---|---|")
    for _ in range(2):
        for mode in ("always", "never"):
            out = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True,
                                 text=True, check=True).stdout
            print(out.strip().splitlines()[-1].replace("always", "bundle").replace(
                "never", "march"), flush=True)


if __name__ == "__main__":
    main()
