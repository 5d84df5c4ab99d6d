"""Posterior sampling with emcee: a jitted, vmapped JAX log-probability (``vectorize=True``),
an HDF5 backend that survives interruption, and autocorrelation-time convergence checks."""

from __future__ import annotations

import signal
from dataclasses import dataclass

import emcee
import jax
import jax.numpy as jnp
import numpy as np

from ._fit import make_log_likelihood
from ._params import ParamSpace

MIN_TAU_MULTIPLE = 50


def make_log_prob(model, space: ParamSpace, data, noise, mask=None, weights=None):
    """``theta -> log prior + log likelihood`` (scalar); ``-inf`` outside the bounds, never NaN
    (the model is evaluated at the bounds-clipped point and the result discarded)."""
    ll = make_log_likelihood(model, space, data, noise, mask, weights)

    def log_prob(theta):
        lp = space.log_prior(theta)
        val = ll(space.clip(theta))
        out = jnp.where(jnp.isfinite(lp), lp + val, -jnp.inf)
        return jnp.where(jnp.isnan(out), -jnp.inf, out)

    return log_prob


def vectorized(log_prob):
    """emcee ``vectorize=True`` callable: (nwalkers, ndim) NumPy -> (nwalkers,) NumPy."""
    f = jax.jit(jax.vmap(log_prob))
    return lambda coords: np.asarray(f(jnp.asarray(coords)))


def per_walker(log_prob):
    """emcee scalar callable (one jitted call per walker)."""
    f = jax.jit(log_prob)
    return lambda theta: float(f(jnp.asarray(theta)))


class _StopFlag:
    """SIGINT/SIGTERM set a flag; the sampling loop stops after the step in progress has been
    written to the backend (so a resumed run loses no samples)."""

    def __init__(self):
        self.signum = None
        self._old = {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame):
        self.signum = signum

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        return False


@dataclass
class RunInfo:
    iterations: int  # stored in the backend after this run
    new: int  # added by this run
    interrupted: str | None  # signal name if stopped early


def initial_ball(theta, scale, nwalkers, space: ParamSpace, rng):
    """Walkers in a Gaussian ball about ``theta`` (width ``scale``), kept inside the bounds."""
    theta = np.asarray(theta, float)
    scale = np.maximum(np.asarray(scale, float), 1e-8 * (1.0 + np.abs(theta)))
    p = theta + scale * rng.standard_normal((nwalkers, theta.size))
    lo, hi = space.lower, space.upper
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    return np.clip(p, lo + 1e-6 * span, hi - 1e-6 * span)


def run_emcee(log_prob_vec, ndim, *, nwalkers, nsteps, backend_path, seed, p0=None,
              resume=False, progress=True, report=None, report_every: int = 50):
    """Run (or resume) an ensemble to ``nsteps`` stored iterations with an HDF5 backend.

    Fresh runs need ``p0`` (nwalkers, ndim) and reset the backend; ``resume=True`` continues
    from the backend's last state and random state (same seed -> the same chain as an
    uninterrupted run). SIGINT/SIGTERM stop after the current step is written.
    ``report(i)`` is called every ``report_every`` iterations.
    """
    if nwalkers < 2 * ndim:
        raise ValueError(f"sampler.walkers={nwalkers} must be >= 2 x the number of free "
                         f"parameters ({2 * ndim}).")
    backend = emcee.backends.HDFBackend(str(backend_path))
    if resume:
        done = backend.iteration
        if done == 0:
            raise ValueError(f"--resume: {backend_path} holds no samples to resume from.")
        if backend.shape != (nwalkers, ndim):
            raise ValueError(f"--resume: {backend_path} has (walkers, ndim) = {backend.shape}, "
                             f"the spec asks for {(nwalkers, ndim)}.")
        start = backend.get_last_sample()  # coords, log-probs and the random state
    else:
        backend.reset(nwalkers, ndim)
        done = 0
        start = np.asarray(p0, float)
    sampler = emcee.EnsembleSampler(nwalkers, ndim, log_prob_vec, vectorize=True,
                                    backend=backend)
    if not resume:
        sampler.random_state = np.random.RandomState(seed).get_state()
    remaining = max(0, nsteps - done)
    new = 0
    bar = None
    if progress and remaining:
        from tqdm import tqdm

        bar = tqdm(total=nsteps, initial=done, desc="sample", unit="step")
    with _StopFlag() as stop:
        if remaining:
            for _ in sampler.sample(start, iterations=remaining, store=True):
                new += 1
                if bar is not None:
                    bar.update(1)
                if report is not None and (done + new) % report_every == 0:
                    report(done + new)
                if stop.signum is not None:
                    break
    if bar is not None:
        bar.close()
    name = None if stop.signum is None else signal.Signals(stop.signum).name
    return sampler, backend, RunInfo(iterations=backend.iteration, new=new, interrupted=name)


def autocorr(chain):
    """Integrated autocorrelation time per parameter (emcee, tol=0: always returns)."""
    return emcee.autocorr.integrated_time(chain, tol=0, quiet=True)


class ChainTooShort(RuntimeError):
    """The chain is shorter than 50 autocorrelation times: summaries would not be reliable."""


def check_converged(chain, *, force: bool = False, multiple: int = MIN_TAU_MULTIPLE):
    """``(tau, ok)``; raises :class:`ChainTooShort` when ``len < multiple * max tau`` unless
    ``force``."""
    tau = autocorr(chain)
    n = chain.shape[0]
    ok = bool(np.all(np.isfinite(tau)) and n >= multiple * np.max(tau))
    if not ok and not force:
        raise ChainTooShort(
            f"chain has {n} steps but max tau = {np.max(tau):.1f}: it needs >= {multiple} tau "
            f"= {multiple * np.max(tau):.0f} steps before it can be summarised; run longer "
            "(--resume continues it) or force the summary (--force).")
    return tau, ok


def summarise(samples, labels):
    """Median and 68 % / 95 % central credible intervals per column."""
    q = np.percentile(samples, [2.5, 16, 50, 84, 97.5], axis=0)
    return {lab: {"median": float(q[2, i]), "ci68": [float(q[1, i]), float(q[3, i])],
                  "ci95": [float(q[0, i]), float(q[4, i])]} for i, lab in enumerate(labels)}
