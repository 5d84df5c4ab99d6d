"""Sharded equals single-device, on 4 forced CPU host devices (a subprocess: the device count
is fixed when JAX starts)."""

import os
import pathlib
import subprocess
import sys

import pytest

HERE = pathlib.Path(__file__).resolve().parent
DENSITY = HERE.parents[1] / "models" / "nebulae" / "shell_density.npy"


def _run(*args):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        " --xla_force_host_platform_device_count=4").strip()
    r = subprocess.run([sys.executable, str(HERE / "_sharded_check.py"), *args], env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"OK {args[0]}" in r.stdout


def test_sharded_render_equals_single_device():
    """Deterministic single scattering bitwise; path tracer: same seed, same samples (equal to
    rounding; see _sharded_check.py)."""
    _run("render", str(DENSITY))


@pytest.mark.slow  # 90 s; sharding equality stays in the default run through the render test
def test_sharded_planeparallel_batch_equals_single_device():
    _run("planeparallel")


def test_device_argument_errors():
    from pmastro.parallel import device_mesh, sharded_map

    with pytest.raises(ValueError, match="devices=9"):
        device_mesh(9)
    with pytest.raises(ValueError, match="devices='gpu'"):
        device_mesh("gpu")
    import jax.numpy as jnp

    with pytest.raises(ValueError, match="batch axis first"):
        sharded_map(lambda a, b: a + b, jnp.ones(3), jnp.ones(4), devices=1)
