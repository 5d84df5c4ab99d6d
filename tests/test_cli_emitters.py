"""`pmastro`'s jobs run with XLA:CPU's loop emitters (pmastro/cli.py): the flag is added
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


def test_the_cli_sets_it_for_its_jobs_only(monkeypatch):
    """`pmastro render | planeparallel | dehaze | fit | sample` ask for the loop emitters before
    they import their modules (JAX reads XLA_FLAGS once); `bench` and `demo` keep XLA's
    defaults (the benchmarks' recorded tables were measured with them)."""
    import importlib

    import pmastro.cli as cli

    targets = {"render": ("pmastro.render_cli", "main"),
               "planeparallel": ("pmastro.planeparallel._cli", "main"),
               "dehaze": ("pmastro.dehaze.cli", "main"), "fit": ("pmastro.nebula.cli", "fit_main"),
               "sample": ("pmastro.nebula.cli", "sample_main"), "demo": ("pmastro.demo", "main"),
               "bench": ("pmastro.bench.report", "main")}
    assert set(cli.JOBS_WITH_LOOP_EMITTERS) == set(targets) - {"demo", "bench"}
    for cmd, (mod, name) in targets.items():
        calls = []
        monkeypatch.setattr(cli, "use_loop_emitters", lambda calls=calls: calls.append(1))
        monkeypatch.setattr(importlib.import_module(mod), name, lambda argv: 0)
        args = [cmd, "report"] if cmd == "bench" else [cmd]
        assert cli.main(args) == 0
        assert calls == ([1] if cmd in cli.JOBS_WITH_LOOP_EMITTERS else []), cmd
