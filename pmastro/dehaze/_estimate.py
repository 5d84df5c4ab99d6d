"""The scene's atmosphere from the image: dark-object constraints across bands.

Statistic: per band, the ``percentile``-th percentile (default 1 %) of the valid TOA
reflectance after a ``smooth`` x ``smooth`` box mean (which divides the sensor noise by
``smooth`` and keeps single noisy pixels from defining the darkest object). The darkest objects
are assumed to have surface reflectance ``rho_dark ~ N(dark_rho_mean, dark_rho_sd^2)`` per band
(from the sensor TOML), independent across bands. Marginalising rho_dark to first order, the
likelihood of the dark statistic ``d_b`` is Gaussian::

    d_b ~ N(F_b(m_b; AOD, alpha),  sigma_obs_b^2 + (dF_b/drho (m_b) sd_b)^2)

with ``F_b`` the forward model of :mod:`._model` (through the lookup table). Priors:
AOD550 ~ Uniform(aod_min, aod_max) and alpha ~ N(alpha_mean, alpha_sd^2) truncated to
[alpha_min, alpha_max]. The MAP is found with optimistix (BFGS on unconstrained coordinates).

The posterior has two dimensions, so by default (``method="grid"``) it is integrated
deterministically: the log posterior on a coarse grid over the whole prior box, then on a fine
grid (161 x 161 nodes) over the box where the coarse values lie within 30 of the maximum
(about +-7.7 sd for a Gaussian, so an sd spans ~10 cells), repeated while that box shrinks.
Means, sds, central intervals (from the marginal CDFs by cumulative trapezoid sums) and the
covariance of the atmospheric terms are weighted sums over the nodes: no Monte Carlo noise and
no chain to converge. ``method="emcee"`` samples it with emcee instead (``vectorize=True``,
jitted vmapped log-probability; 16 walkers, ``n_steps``), as a cross-check.
"""

from __future__ import annotations

import dataclasses

import emcee
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._model import Terms, TermsLUT
from ._sensors import Band

__all__ = ["Prior", "DarkStats", "dark_statistics", "AtmospherePosterior", "estimate_atmosphere",
           "grid_posterior", "log_posterior", "terms_covariance"]


@dataclasses.dataclass(frozen=True)
class Prior:
    aod_min: float = 0.0
    aod_max: float = 1.5
    alpha_mean: float = 1.3
    alpha_sd: float = 0.5
    alpha_min: float = -0.5
    alpha_max: float = 3.0


@dataclasses.dataclass(frozen=True)
class DarkStats:
    value: np.ndarray       # (nb,) dark-object TOA reflectance per band
    sigma_obs: np.ndarray   # (nb,) its standard deviation from sensor noise
    n_valid: int


def box_mean(x, size):
    """size x size box mean of the last two axes, edges replicated ("nearest"): the k^2
    shifted copies summed in one fixed order, so a pixel's value does not depend on where it
    sits in the array (a tile with its halo gives bit-for-bit the whole image's value, which
    running-sum filters such as scipy.ndimage.uniform_filter do not)."""
    h = size // 2
    pad = [(0, 0)] * (x.ndim - 2) + [(h, size - 1 - h)] * 2
    xp = np.pad(np.asarray(x, float), pad, mode="edge")
    H, W = x.shape[-2:]
    acc = np.zeros(x.shape, float)
    for i in range(size):
        for j in range(size):
            acc += xp[..., i:i + H, j:j + W]
    return acc / (size * size)


def dark_statistics(rho_toa, *, valid=None, noise_sd=0.0, percentile=1.0, smooth=3):
    """Per-band dark-object statistic of a (bands, H, W) TOA image (NaN = nodata)."""
    a = np.asarray(rho_toa, float)
    if a.ndim != 3:
        raise ValueError(f"rho_toa must be (bands, rows, cols), got shape {a.shape}.")
    ok = np.all(np.isfinite(a), axis=0) if valid is None else (np.asarray(valid, bool)
                                                             & np.all(np.isfinite(a), axis=0))
    if smooth > 1:
        okf = box_mean(ok.astype(float), smooth) > 1 - 1e-9
        sm = box_mean(np.where(ok[None], a, 0.0), smooth)
    else:
        okf, sm = ok, a
    n = int(okf.sum())
    if n < 100:
        raise ValueError(f"only {n} valid pixels: too few to estimate the atmosphere "
                         f"(need >= 100).")
    vals = np.array([np.percentile(b[okf], percentile) for b in sm])
    nsd = np.broadcast_to(np.asarray(noise_sd, float), vals.shape) / max(smooth, 1)
    return DarkStats(value=vals, sigma_obs=np.array(nsd, float), n_valid=n)


def log_posterior(theta, lut: TermsLUT, geometry, dark_value, sigma_obs, rho_mean, rho_sd,
                  prior: Prior, use=None):
    """Log posterior of theta = (AOD550, alpha); -inf outside the prior, never NaN."""
    aod, alpha = theta[0], theta[1]
    inside = ((aod > prior.aod_min) & (aod < prior.aod_max) & (alpha > prior.alpha_min)
              & (alpha < prior.alpha_max) & (aod < lut.tau_max * 0.999))
    aod_s = jnp.where(inside, aod, 0.1)
    alpha_s = jnp.where(inside, alpha, 1.0)
    t = lut.terms(aod_s, alpha_s, *geometry)
    den = 1.0 - t.s * rho_mean
    pred = t.path + t.t * rho_mean / den
    dfdr = t.t / (den * den)
    var = sigma_obs**2 + (dfdr * rho_sd) ** 2
    terms = (dark_value - pred) ** 2 / var + jnp.log(2 * jnp.pi * var)
    if use is not None:  # bands left out of the estimation (e.g. unmodelled gas absorption)
        terms = jnp.where(use, terms, 0.0)
    ll = -0.5 * jnp.sum(terms)
    lp = -0.5 * ((alpha_s - prior.alpha_mean) / prior.alpha_sd) ** 2
    return jnp.where(inside, ll + lp, -jnp.inf)


@dataclasses.dataclass
class AtmospherePosterior:
    aod_550: float
    aod_550_sd: float
    angstrom_exponent: float
    angstrom_exponent_sd: float
    aod_interval_68: tuple[float, float]
    aod_interval_95: tuple[float, float]
    angstrom_interval_68: tuple[float, float]
    angstrom_interval_95: tuple[float, float]
    map_aod_550: float
    map_angstrom_exponent: float
    samples: np.ndarray          # (n, 2) posterior samples of (AOD550, alpha)
    acceptance: float            # emcee's mean acceptance fraction (NaN for the grid)
    terms: Terms                 # posterior-mean terms per band
    terms_cov: np.ndarray        # (nb, 3, 3) posterior covariance of (path, T, S)
    dark: DarkStats
    method: str = "grid"

    def summary(self) -> dict:
        r = lambda x: float(np.round(x, 6))
        return {
            "aod_550": r(self.aod_550), "aod_550_sd": r(self.aod_550_sd),
            "aod_550_interval_68": [r(x) for x in self.aod_interval_68],
            "aod_550_interval_95": [r(x) for x in self.aod_interval_95],
            "angstrom_exponent": r(self.angstrom_exponent),
            "angstrom_exponent_sd": r(self.angstrom_exponent_sd),
            "angstrom_exponent_interval_68": [r(x) for x in self.angstrom_interval_68],
            "angstrom_exponent_interval_95": [r(x) for x in self.angstrom_interval_95],
            "map_aod_550": r(self.map_aod_550),
            "map_angstrom_exponent": r(self.map_angstrom_exponent),
            "posterior_method": self.method,
            "n_posterior_samples": int(self.samples.shape[0]),
            "emcee_acceptance": None if not np.isfinite(self.acceptance) else r(self.acceptance),
            "dark_object_toa": [r(x) for x in self.dark.value],
        }


@eqx.filter_jit
def _logp_batch(thetas, lut, geo, data, prior, use):
    """log_posterior at (n, 2) points; module level so one compiled program serves every
    scene (the data are arguments, not constants closed over)."""
    return jax.vmap(lambda th: log_posterior(th, lut, tuple(geo), *data, prior, use))(thetas)


@eqx.filter_jit
def _terms_batch(thetas, lut, geo):
    return jax.vmap(lambda th: lut.terms(th[0], th[1], *geo))(thetas)


@eqx.filter_jit
def _map_solve(z0, lut, geo, data, prior, use, lo, hi):
    def to_theta(z):
        aod = lo + (hi - lo) * jax.nn.sigmoid(z[0])
        alpha = prior.alpha_min + (prior.alpha_max - prior.alpha_min) * jax.nn.sigmoid(z[1])
        return jnp.stack([aod, alpha])

    def loss(z, _):
        v = log_posterior(to_theta(z), lut, tuple(geo), *data, prior, use)
        return -jnp.where(jnp.isfinite(v), v, -1e30)

    sol = optx.minimise(loss, optx.BFGS(rtol=1e-8, atol=1e-8), z0, max_steps=200, throw=False)
    ok = sol.result == optx.RESULTS.successful
    return to_theta(jnp.where(ok, sol.value, z0))


def _fit_map(logp_v, lut, geo, data, prior: Prior, use):
    hi = min(prior.aod_max, 0.999 * lut.tau_max)
    lo = prior.aod_min
    # a coarse grid start: the dark-object likelihood can be multi-modal in (AOD, alpha)
    grid = np.array([(a, b) for a in np.linspace(lo + 0.02, hi - 0.02, 12)
                     for b in np.linspace(prior.alpha_mean - 1.5 * prior.alpha_sd,
                                          prior.alpha_mean + 1.5 * prior.alpha_sd, 5)])
    vals = np.asarray(logp_v(jnp.asarray(grid)))
    th0 = grid[int(np.nanargmax(vals))]
    frac = lambda x, a, b: np.clip((x - a) / (b - a), 1e-4, 1 - 1e-4)
    z0 = jnp.asarray([np.log(frac(th0[0], lo, hi) / (1 - frac(th0[0], lo, hi))),
                      np.log(frac(th0[1], prior.alpha_min, prior.alpha_max)
                             / (1 - frac(th0[1], prior.alpha_min, prior.alpha_max)))])
    best = np.asarray(_map_solve(z0, lut, geo, data, prior, use, jnp.asarray(float(lo)),
                                 jnp.asarray(float(hi))))
    if not np.isfinite(float(np.asarray(logp_v(jnp.asarray(best[None])))[0])):
        best = th0
    return best, th0


def _trapezoid(n):
    t = np.ones(n)
    t[0] = t[-1] = 0.5
    return t


def _marginal_quantiles(nodes, dens, qs):
    """Quantiles of a 1-D density sampled at uniform ``nodes`` (integrating to 1 by the
    trapezoid rule): the CDF by cumulative trapezoid sums, inverted by linear interpolation."""
    h = nodes[1] - nodes[0]
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * h * (dens[1:] + dens[:-1]))])
    cdf /= cdf[-1]
    return tuple(float(np.interp(q, cdf, nodes)) for q in qs)


GRID_FINE = 161   # fine-grid nodes per axis
GRID_SPAN = 30.0  # the next box holds the nodes within this of the max log posterior


def grid_posterior(logp_v, lo, hi, n_fine=GRID_FINE, max_refine=4):
    """Posterior of a 2-D parameter by deterministic quadrature.

    ``logp_v`` maps (n, 2) points to (n,) log densities (-inf outside the support); ``lo``,
    ``hi`` (2,) the support's box. Returns (nodes_x, nodes_y, masses (nx, ny) summing to 1):
    trapezoid-rule weights times the density, so moments are second-order accurate also when
    the box edge cuts the mass (the prior bounds)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)

    def evaluate(a, b):
        xs = np.linspace(a[0], b[0], n_fine)
        ys = np.linspace(a[1], b[1], n_fine)
        pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
        lp = np.asarray(logp_v(jnp.asarray(pts))).reshape(n_fine, n_fine)
        return xs, ys, lp

    # first pass over the whole box (interior nodes: the prior box is open)
    eps = 1e-6 * (hi - lo)
    a, b = lo + eps, hi - eps
    for _ in range(max_refine + 1):
        xs, ys, lp = evaluate(a, b)
        top = np.max(lp)
        if not np.isfinite(top):
            raise ValueError("the log posterior is -inf on every grid node: no parameter in "
                             "the prior box explains the dark-object statistic.")
        w = np.exp(lp - top) * np.outer(_trapezoid(n_fine), _trapezoid(n_fine))
        w /= w.sum()
        keep = lp > top - GRID_SPAN
        ix = np.flatnonzero(keep.any(1))
        iy = np.flatnonzero(keep.any(0))
        na = np.array([max(xs[max(ix[0] - 1, 0)], lo[0] + eps[0]),
                       max(ys[max(iy[0] - 1, 0)], lo[1] + eps[1])])
        nb = np.array([min(xs[min(ix[-1] + 1, n_fine - 1)], hi[0] - eps[0]),
                       min(ys[min(iy[-1] + 1, n_fine - 1)], hi[1] - eps[1])])
        # done once the box holding the mass is (nearly) the box evaluated
        if not np.any((nb - na) < 0.9 * (b - a)):
            break
        a, b = na, nb
    return xs, ys, w


def estimate_atmosphere(rho_toa, lut: TermsLUT, bands: tuple[Band, ...], geometry, *,
                        valid=None, noise_sd=0.002, prior: Prior | None = None,
                        percentile=1.0, smooth=3, method="grid", n_walkers=16, n_steps=600,
                        n_burn=200, seed=0, dark: DarkStats | None = None,
                        use=None) -> AtmospherePosterior:
    """MAP (optimistix) then posterior of (AOD550, alpha) from a (bands, H, W) image.

    ``geometry`` = (sun zenith, view zenith, relative azimuth) [deg]; ``use`` (n_bands,) bool:
    bands that enter the likelihood (default all). ``method``: "grid" (deterministic
    quadrature, the default) or "emcee" (``n_walkers`` x ``n_steps``, ``n_burn`` discarded).
    ``samples`` holds 4000 draws from the grid posterior (seeded) or the emcee chain."""
    prior = Prior() if prior is None else prior
    if method not in ("grid", "emcee"):
        raise ValueError(f"method={method!r} is not allowed: 'grid' or 'emcee'.")
    if len(bands) != len(lut.band_names):
        raise ValueError(f"{len(bands)} bands given for a table of {len(lut.band_names)}.")
    if dark is None:
        dark = dark_statistics(rho_toa, valid=valid, noise_sd=noise_sd, percentile=percentile,
                               smooth=smooth)
    f64 = lambda x: jnp.asarray(np.asarray(x, float))
    geo = f64([float(g) for g in geometry])
    data = (f64(dark.value), f64(dark.sigma_obs), f64([b.dark_rho_mean for b in bands]),
            f64([b.dark_rho_sd for b in bands]))
    use = None if use is None else jnp.asarray(np.asarray(use, bool))
    clut = lut.canonical()
    logp_v = lambda th: _logp_batch(f64(th), clut, geo, data, prior, use)
    theta_map, _ = _fit_map(logp_v, clut, geo, data, prior, use)
    rng = np.random.default_rng(seed)

    def stack_terms(th):
        tv = _terms_batch(f64(th), clut, geo)
        return np.stack([np.asarray(tv.path), np.asarray(tv.t_down * tv.t_up),
                         np.asarray(tv.s)], axis=-1)  # (n, nb, 3)

    if method == "grid":
        hi_aod = min(prior.aod_max, 0.999 * lut.tau_max)
        xs, ys, w = grid_posterior(logp_v, (prior.aod_min, prior.alpha_min),
                                   (hi_aod, prior.alpha_max))
        mx, my = w.sum(1), w.sum(0)  # marginal masses (trapezoid weights included)
        mean_x, mean_y = float(mx @ xs), float(my @ ys)
        sd_x = float(np.sqrt(max(mx @ xs**2 - mean_x**2, 0.0)))
        sd_y = float(np.sqrt(max(my @ ys**2 - mean_y**2, 0.0)))
        dx, dy = mx / _trapezoid(xs.size), my / _trapezoid(ys.size)  # marginal densities
        stats = dict(
            aod_550=mean_x, aod_550_sd=sd_x, angstrom_exponent=mean_y,
            angstrom_exponent_sd=sd_y,
            aod_interval_68=_marginal_quantiles(xs, dx, (0.16, 0.84)),
            aod_interval_95=_marginal_quantiles(xs, dx, (0.025, 0.975)),
            angstrom_interval_68=_marginal_quantiles(ys, dy, (0.16, 0.84)),
            angstrom_interval_95=_marginal_quantiles(ys, dy, (0.025, 0.975)))
        # terms moments: exact weighted sums over the nodes that carry the mass
        flat = w.reshape(-1)
        sel = np.flatnonzero(flat > 1e-12 * flat.max())
        pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)[sel]
        ww = flat[sel] / flat[sel].sum()
        stack = stack_terms(pts)
        mean = np.einsum("n,nbi->bi", ww, stack)
        dev = stack - mean
        cov = np.einsum("n,nbi,nbj->bij", ww, dev, dev)
        # draws for downstream use: a node by its mass, jittered uniformly inside its cell
        # (clipped to the box)
        cells = rng.choice(flat.size, size=4000, p=flat)
        hx, hy = xs[1] - xs[0], ys[1] - ys[0]
        samples = np.stack([
            np.clip(xs[cells // ys.size] + hx * (rng.random(4000) - 0.5), xs[0], xs[-1]),
            np.clip(ys[cells % ys.size] + hy * (rng.random(4000) - 0.5), ys[0], ys[-1])], -1)
        acceptance = float("nan")
    else:
        p0 = theta_map[None, :] + rng.normal(size=(n_walkers, 2)) * np.array([0.01, 0.05])
        p0[:, 0] = np.clip(p0[:, 0], prior.aod_min + 1e-4,
                           min(prior.aod_max, lut.tau_max) - 1e-3)
        p0[:, 1] = np.clip(p0[:, 1], prior.alpha_min + 1e-3, prior.alpha_max - 1e-3)
        sampler = emcee.EnsembleSampler(n_walkers, 2, lambda x: np.asarray(logp_v(f64(x))),
                                        vectorize=True)
        sampler.random_state = np.random.RandomState(seed).get_state()  # noqa: NPY002
        sampler.run_mcmc(p0, n_steps, progress=False)
        samples = sampler.get_chain(discard=n_burn, flat=True)
        q = lambda x, a: tuple(float(v) for v in np.percentile(x, a))
        stats = dict(
            aod_550=float(samples[:, 0].mean()), aod_550_sd=float(samples[:, 0].std()),
            angstrom_exponent=float(samples[:, 1].mean()),
            angstrom_exponent_sd=float(samples[:, 1].std()),
            aod_interval_68=q(samples[:, 0], [16, 84]),
            aod_interval_95=q(samples[:, 0], [2.5, 97.5]),
            angstrom_interval_68=q(samples[:, 1], [16, 84]),
            angstrom_interval_95=q(samples[:, 1], [2.5, 97.5]))
        sub = samples[rng.choice(samples.shape[0], size=min(256, samples.shape[0]),
                                 replace=False)]
        stack = stack_terms(sub)
        mean = stack.mean(axis=0)
        cov = np.einsum("nbi,nbj->bij", stack - mean, stack - mean) / (stack.shape[0] - 1)
        acceptance = float(np.mean(sampler.acceptance_fraction))
    # posterior-mean terms; the inversion uses T = t_down t_up, whose mean is kept exactly
    # (t_down carries it and t_up is 1)
    tmean = Terms(path=f64(mean[:, 0]), t_down=f64(mean[:, 1]), t_up=jnp.ones(mean.shape[0]),
                  s=f64(mean[:, 2]))
    return AtmospherePosterior(
        **stats, map_aod_550=float(theta_map[0]), map_angstrom_exponent=float(theta_map[1]),
        samples=samples, acceptance=acceptance, terms=tmean, terms_cov=cov, dark=dark,
        method=method)


def terms_covariance(lut: TermsLUT, samples, geometry):
    """Posterior covariance (nb, 3, 3) of (path, T, S) over (AOD, alpha) samples (n, 2)."""
    s = jnp.asarray(np.asarray(samples, float))
    tv = jax.vmap(lambda th: lut.terms(th[0], th[1], *geometry))(s)
    st = np.stack([np.asarray(tv.path), np.asarray(tv.t), np.asarray(tv.s)], axis=-1)
    m = st.mean(0)
    return np.einsum("nbi,nbj->bij", st - m, st - m) / (st.shape[0] - 1)
