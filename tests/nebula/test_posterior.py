"""The vmapped log-probability, emcee runs, convergence refusal, interrupt and resume."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import emcee
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import rounding_rtol
from nebula_util import TRUTH, shell_problem, write_spec

from pmastro import nebula

ROOT = Path(__file__).parents[2]


def test_vectorised_log_prob_equals_per_walker():
    model, space, data, sigma = shell_problem(n=12, nz=12)
    lp = nebula.make_log_prob(model, space, data, nebula.Noise(sigma=sigma))
    rng = np.random.default_rng(0)
    th = space.pack(TRUTH) + 0.01 * rng.standard_normal((9, space.ndim))
    th[3, 2] = 5.0  # outside the radius bounds -> -inf, not NaN
    vec = nebula.vectorized(lp)(th)
    one = nebula.per_walker(lp)
    per = np.array([one(t) for t in th])
    assert vec[3] == -np.inf and per[3] == -np.inf
    np.testing.assert_array_equal(np.isfinite(vec), np.isfinite(per))
    ok = np.isfinite(vec)
    np.testing.assert_allclose(vec[ok], per[ok], rtol=rounding_rtol())
    # and it is the Gaussian log likelihood (uniform priors)
    m = np.asarray(model(space.unpack(jnp.asarray(th[0]))))
    np.testing.assert_allclose(vec[0], -0.5 * np.sum(((m - data) / sigma) ** 2),
                               rtol=rounding_rtol())


def test_walkers_must_be_twice_the_parameters(tmp_path):
    with pytest.raises(ValueError, match="walkers=10 must be >= 2 x"):
        nebula.run_emcee(lambda x: np.zeros(len(x)), 6, nwalkers=10, nsteps=5,
                         backend_path=tmp_path / "c.h5", seed=0, p0=np.zeros((10, 6)),
                         progress=False)


def test_refuses_to_summarise_a_short_chain():
    rng = np.random.default_rng(0)
    # an AR(1) chain with tau ~ 2/(1 - 0.98) = 100 and 400 steps: < 50 tau
    x = np.zeros((400, 8, 1))
    for i in range(1, 400):
        x[i] = 0.98 * x[i - 1] + rng.standard_normal((8, 1))
    with pytest.raises(nebula.ChainTooShort, match="needs >= 50 tau"):
        nebula.check_converged(x)
    tau, ok = nebula.check_converged(x, force=True)
    assert not ok and tau[0] > 8


def _run(args, **kw):
    return subprocess.Popen([sys.executable, "-m", "pmastro", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_sigint_then_resume_loses_no_samples(tmp_path):
    from pmastro.nebula.cli import sample_main

    steps = 400
    spec = write_spec(tmp_path / "s.toml", n=10, steps=steps, report=10,
                      **{"seed = 3\n": "seed = 3\nstart = \"init\"\ninit_scale = 0.01\n"})
    out = tmp_path / "run"
    p = _run(["sample", str(spec), "-o", str(out), "--no-progress", "--force"])
    t0 = time.time()
    line = ""
    while "iteration" not in line:  # wait until sampling is under way
        line = p.stdout.readline()
        assert line or p.poll() is None, p.stderr.read()
        assert time.time() - t0 < 120
    p.send_signal(signal.SIGINT)
    rest, err = p.communicate(timeout=60)
    assert p.returncode == 130, (rest, err)
    assert "stopped by SIGINT" in rest
    n_done = emcee.backends.HDFBackend(str(out / "chain.h5"), read_only=True).iteration
    assert 0 < n_done < steps, n_done
    p = _run(["sample", str(spec), "-o", str(out), "--no-progress", "--force", "--resume"])
    rest, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    resumed = emcee.backends.HDFBackend(str(out / "chain.h5"), read_only=True)
    assert resumed.iteration == steps
    # the same seed without interruption (in this process): the identical chain
    ref_dir = tmp_path / "ref"
    assert sample_main([str(spec), "-o", str(ref_dir), "--no-progress", "--force"]) == 0
    ref = emcee.backends.HDFBackend(str(ref_dir / "chain.h5"), read_only=True)
    np.testing.assert_array_equal(resumed.get_chain(), ref.get_chain())
    np.testing.assert_array_equal(resumed.get_log_prob(), ref.get_log_prob())


def test_posterior_covers_truth_small(tmp_path):
    # a short run on a small problem: the truth inside the 99.7 % band of every marginal
    model, space, data, sigma = shell_problem(n=12, nz=12, sigma=0.05, seed=5)
    res = nebula.fit_lm(model, space, data, nebula.Noise(sigma=sigma))
    lp = nebula.make_log_prob(model, space, data, nebula.Noise(sigma=sigma))
    p0 = nebula.initial_ball(res.theta, 0.1 * res.stderr, 12, space, np.random.default_rng(0))
    _, backend, info = nebula.run_emcee(nebula.vectorized(lp), space.ndim, nwalkers=12,
                                        nsteps=600, backend_path=tmp_path / "c.h5", seed=1,
                                        p0=p0, progress=False)
    assert info.iterations == 600 and info.interrupted is None
    flat = backend.get_chain(discard=200, flat=True)
    z = (flat.mean(0) - space.pack(TRUTH)) / flat.std(0)
    assert np.all(np.abs(z) < 3.5), z
    # the LM covariance and the posterior spread agree (Gaussian posterior) to ~30 %
    np.testing.assert_allclose(flat.std(0), res.stderr, rtol=0.35)
