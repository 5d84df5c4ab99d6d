"""`pmastro planeparallel` runs with XLA:CPU's loop emitters (pmastro/cli.py): the flag is added
to XLA_FLAGS before JAX's CPU client exists, never over a setting of the user's, and not
claimed once the client exists."""

import json
import os
import subprocess
import sys

import pytest

CHILD = """
import json, os, sys
from pmastro.cli import use_loop_emitters
if sys.argv[1] == "late":
    import jax.numpy as jnp
    jnp.zeros(1).block_until_ready()  # the CPU client now exists
ok = use_loop_emitters()
import jax
print(json.dumps([ok, os.environ.get("XLA_FLAGS", ""), jax.device_count()]))
"""


def _child(mode, xla_flags):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    r = subprocess.run([sys.executable, "-c", CHILD, mode], env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("given", [None, "--xla_force_host_platform_device_count=2"])
def test_flag_added_before_jax_starts_and_other_flags_kept(given):
    ok, flags, n_dev = _child("early", given)
    assert ok
    assert "--xla_cpu_use_fusion_emitters=false" in flags.split()
    if given:
        assert given in flags.split()
        assert n_dev == 2  # the user's flag still took effect


def test_users_setting_wins():
    ok, flags, _ = _child("early", "--xla_cpu_use_fusion_emitters=true")
    assert not ok
    assert flags == "--xla_cpu_use_fusion_emitters=true"


def test_not_claimed_after_jax_started():
    ok, flags, _ = _child("late", None)
    assert not ok
    assert "fusion_emitters" not in flags
