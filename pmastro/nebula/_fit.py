"""Fitting image models with optimistix.

- :func:`fit_lm`: Levenberg-Marquardt on the noise-normalised residuals (parametric models,
  a few to a few tens of parameters); Gauss-Newton covariance ``(J^T J)^-1`` at the optimum.
- :func:`fit_matrix_free`: regularised least squares for grids, minimised by L-BFGS on
  ``0.5 |r|^2 + weight * R(u)`` with gradients by reverse mode (one VJP per step): no Jacobian,
  dense or otherwise, is formed.

Both see only a pure ``params -> image`` function.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._models import smoothness, total_variation
from ._params import ParamSpace


@dataclass(frozen=True)
class Noise:
    """``kind="gaussian"``: per-pixel standard deviation ``sigma`` (scalar or image).
    ``kind="poisson"``: data are counts (``gain`` image units per count); the LM residuals are
    signed Poisson deviance residuals, so ``sum r^2`` is the deviance."""

    kind: str = "gaussian"
    sigma: float | np.ndarray = 1.0
    gain: float = 1.0

    def __post_init__(self):
        if self.kind not in ("gaussian", "poisson"):
            raise ValueError(f"Noise.kind={self.kind!r}; allowed: 'gaussian', 'poisson'.")
        if self.kind == "gaussian" and np.any(np.asarray(self.sigma) <= 0):
            raise ValueError("Noise.sigma must be > 0.")
        if not self.gain > 0:
            raise ValueError(f"Noise.gain={self.gain!r} must be > 0.")


def _poisson_dev_residual(d, m):
    """sign(m - d) sqrt(2 (m - d + d log(d / m))), stable in both precisions.

    With ``x = (d - m) / m`` the deviance is ``2 m f(x)``, ``f(x) = (1 + x) log1p(x) - x``.
    Near ``d = m`` the direct ``f`` cancels (its relative error is ~eps/|x|: in float32 it
    rounded to 0 within ~3e-4 of the model and the square root's derivative became inf), so
    for ``|x| < 0.1`` the residual is ``-x sqrt(2 m h(x))`` with ``h = f / x^2`` from its
    series ``sum_{n>=2} (-x)^(n-2) / (n (n - 1))`` (16 terms: truncation < 1e-18 relative);
    it equals the Pearson residual ``(m - d) / sqrt(m)`` at ``d = m`` and is smooth there.
    ``d = 0`` gives ``f = 1`` (the ``d log d`` term is 0)."""
    m = jnp.maximum(m, 1e-12)
    x = (d - m) / m
    small = jnp.abs(x) < 0.1
    xs = jnp.where(small, x, 0.0)
    h = jnp.zeros_like(xs)
    for n in range(17, 1, -1):  # Horner in -x
        h = 1.0 / (n * (n - 1)) - xs * h
    r_small = -xs * jnp.sqrt(2.0 * m * h)
    xb = jnp.where(small, 1.0, x)
    pos = d > 0
    dlog = jnp.where(pos, (1.0 + xb) * jnp.log1p(jnp.where(pos, xb, 0.0)), 0.0)
    f = jnp.maximum(dlog - xb, jnp.finfo(jnp.result_type(xb)).tiny)
    r_big = -jnp.sign(xb) * jnp.sqrt(2.0 * m * f)
    return jnp.where(small, r_small, r_big)


def _pixel_weights(data, mask, weights):
    """Per-pixel weights: 1, times the mask (False -> 0), times the user's weights."""
    w = jnp.ones(data.shape, data.dtype)
    if mask is not None:
        w = w * jnp.asarray(mask, data.dtype)
    if weights is not None:
        w = w * jnp.asarray(weights, data.dtype)
    return w


def make_residuals(model, space: ParamSpace, data, noise: Noise, mask=None, weights=None):
    """``theta -> r`` (flattened), with ``sum r^2 = chi^2`` (Gaussian) or the deviance
    (Poisson); masked pixels (mask False) contribute 0."""
    data = jnp.asarray(data)
    w = _pixel_weights(data, mask, weights)
    sw = jnp.sqrt(w)
    if noise.kind == "gaussian":
        inv = 1.0 / jnp.asarray(noise.sigma, data.dtype)

        def res(theta):
            return ((model(space.unpack(theta)) - data) * inv * sw).ravel()
    else:
        counts = data / noise.gain

        def res(theta):
            mu = model(space.unpack(theta)) / noise.gain
            return (_poisson_dev_residual(counts, mu) * sw).ravel()
    return res


def make_log_likelihood(model, space: ParamSpace, data, noise: Noise, mask=None, weights=None):
    """``theta -> log L`` (Gaussian: ``-chi^2/2``; Poisson: ``sum w (d log mu - mu)``)."""
    data = jnp.asarray(data)
    w = _pixel_weights(data, mask, weights)
    if noise.kind == "gaussian":
        res = make_residuals(model, space, data, noise, mask, weights)
        return lambda theta: -0.5 * jnp.sum(res(theta) ** 2)
    counts = data / noise.gain

    def ll(theta):
        mu = jnp.maximum(model(space.unpack(theta)) / noise.gain, 1e-300)
        return jnp.sum(w * (counts * jnp.log(mu) - mu))
    return ll


@dataclass
class FitResult:
    theta: np.ndarray  # free parameters (flat)
    params: dict  # full params dict (numpy)
    covariance: np.ndarray | None  # Gauss-Newton (J^T J)^-1 [free x free], None if not formed
    image: np.ndarray  # fitted model image(s)
    residuals: np.ndarray  # data - model
    normalised_residuals: np.ndarray  # (data - model)/sigma, 0 where masked (Gaussian)
    chi2: float
    dof: int
    result: str  # optimistix RESULTS message ("" = successful)
    successful: bool
    num_steps: int
    labels: list

    @property
    def stderr(self):
        return None if self.covariance is None else np.sqrt(np.diag(self.covariance))


def _result_msg(sol):
    ok = bool(sol.result == optx.RESULTS.successful)
    msg = "successful" if ok else optx.RESULTS[sol.result]
    return ok, str(msg)


def _default_tol(tol, wanted: float, dtype) -> float:
    """``tol``, or if None ``wanted`` raised to ``sqrt(eps)`` of ``dtype`` (the usual floor
    for a minimiser: the objective resolves a minimum's position to ~sqrt(eps) only). In
    float32 (sqrt(eps) = 3.5e-4) a 1e-6, and even a 1e-4, stopping test was never met: the
    LM fits in tests/nebula/test_fit.py reached the float64 optimum's pulls to 1e-6 and
    then ran to ``max_steps``, no step decreasing the rounded objective any more."""
    return float(tol) if tol is not None else max(wanted, float(jnp.finfo(dtype).eps) ** 0.5)


def fit_lm(model, space: ParamSpace, data, noise: Noise, *, mask=None, weights=None,
           theta0=None, rtol: float | None = None, atol: float | None = None,
           max_steps: int = 256):
    """Levenberg-Marquardt (optimistix) on the normalised residuals, inside the parameter
    bounds; returns a :class:`FitResult` with the Gauss-Newton covariance ``(J^T J)^-1``
    (forward-mode J in the model parameters; meaningful for an optimum inside the bounds).
    ``rtol``, ``atol``: the solver's; by default 1e-6, or sqrt(eps) where the data's float
    dtype (float32) cannot meet that."""
    res = make_residuals(model, space, data, noise, mask, weights)
    dtype = jnp.asarray(data).dtype
    rtol, atol = _default_tol(rtol, 1e-6, dtype), _default_tol(atol, 1e-6, dtype)
    theta0 = space.initial() if theta0 is None else theta0
    u0 = jnp.asarray(space.to_unbounded(theta0), dtype)
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    # LM in an unconstrained u (logistic map onto each finite bound interval)
    sol = optx.least_squares(lambda u, _: res(space.from_unbounded(u)), solver, u0,
                             max_steps=max_steps, throw=False)
    theta = space.from_unbounded(sol.value)
    # Gauss-Newton covariance in theta itself (= D cov_u D with D = dtheta/du)
    J = jax.jacfwd(res)(theta)
    JtJ = np.asarray(J.T @ J)
    try:
        cov = np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(JtJ)
    ok, msg = _result_msg(sol)
    return _finish(model, space, data, noise, mask, weights, res, theta, cov, ok, msg,
                   int(sol.stats["num_steps"]))


def _finish(model, space, data, noise, mask, weights, res, theta, cov, ok, msg, steps):
    params = space.unpack(theta)
    img = np.asarray(model(params))
    data = np.asarray(data)
    r = np.asarray(res(theta)).reshape(data.shape)
    n_used = int(np.sum(np.asarray(mask)) if mask is not None else data.size)
    return FitResult(theta=np.asarray(theta), params={k: np.asarray(v) for k, v in params.items()},
                     covariance=cov, image=img, residuals=data - img,
                     normalised_residuals=-r, chi2=float(np.sum(r**2)),
                     dof=n_used - space.ndim, result=msg, successful=ok, num_steps=steps,
                     labels=space.labels)


def regulariser(kind: str, weight: float, key: str, reference=None):
    """``theta-dict -> weight * R(params[key] - reference)`` with R = "smoothness" or "tv"
    (of the log-density, or of its log-ratio to a reference model), or ``None``."""
    if kind in (None, "none") or weight == 0:
        return None
    ref = 0.0 if reference is None else jnp.asarray(reference)
    if kind == "smoothness":
        return lambda p: weight * smoothness(p[key] - ref)
    if kind == "tv":
        return lambda p: weight * total_variation(p[key] - ref)
    raise ValueError(f"regularisation={kind!r}; allowed: 'smoothness', 'tv', 'none'.")


def fit_matrix_free(model, space: ParamSpace, data, noise: Noise, *, reg=None, mask=None,
                    weights=None, theta0=None, rtol: float | None = None,
                    atol: float | None = None, max_steps: int = 2000, solver: str = "lbfgs"):
    """Minimise ``0.5 |r(theta)|^2 + reg(params)`` matrix-free (L-BFGS or nonlinear CG; each
    step costs one forward and one reverse pass). No covariance is formed (``None``).
    ``rtol``, ``atol``: by default 1e-7, or sqrt(eps) of the data's float dtype if larger."""
    res = make_residuals(model, space, data, noise, mask, weights)
    dtype = jnp.asarray(data).dtype
    rtol, atol = _default_tol(rtol, 1e-7, dtype), _default_tol(atol, 1e-7, dtype)

    def objective(theta, _):
        f = 0.5 * jnp.sum(res(theta) ** 2)
        if reg is not None:
            f = f + reg(space.unpack(theta))
        return f

    theta0 = jnp.asarray(space.initial() if theta0 is None else theta0, jnp.asarray(data).dtype)
    if solver == "lbfgs":
        opt = optx.LBFGS(rtol=rtol, atol=atol)
    elif solver == "nonlinear_cg":
        opt = optx.NonlinearCG(rtol=rtol, atol=atol)
    else:
        raise ValueError(f"solver={solver!r}; allowed: 'lbfgs', 'nonlinear_cg'.")
    sol = optx.minimise(objective, opt, theta0, max_steps=max_steps, throw=False)
    ok, msg = _result_msg(sol)
    return _finish(model, space, data, noise, mask, weights, res, sol.value, None, ok, msg,
                   int(sol.stats["num_steps"]))


def fit_shell_to_voxel_views(model, data, noise: Noise, *, max_steps: int = 200):
    """A spherical shell (centre, radius, Gaussian width, log peak: 6 parameters) fitted by
    Levenberg-Marquardt to a :class:`VoxelImages` data set; returns ``(theta, log_n)`` with
    ``log_n`` its log-density on the grid (floored at 1e-3 of the peak), a starting point and
    reference for the voxel refinement."""
    n, h = model.n, model.half
    c = (jnp.arange(n, dtype=jnp.asarray(data).dtype) + 0.5) * 2 * h / n - h
    Z, Y, X = jnp.meshgrid(c, c, c, indexing="ij")

    def vol(th):
        R = jnp.sqrt((X - th[0]) ** 2 + (Y - th[1]) ** 2 + (Z - th[2]) ** 2)
        return jnp.exp(th[5] - 0.5 * ((R - th[3]) / th[4]) ** 2)

    inv = 1.0 / jnp.asarray(noise.sigma)
    d = jnp.asarray(data)
    tol = _default_tol(None, 1e-8, d.dtype)
    sol = optx.least_squares(lambda th, _: ((model.images_of(vol(th)) - d) * inv).ravel(),
                             optx.LevenbergMarquardt(rtol=tol, atol=tol),
                             jnp.asarray([0.0, 0.0, 0.0, 0.5 * h, 0.1 * h, 0.0], d.dtype),
                             max_steps=max_steps, throw=False)
    v = vol(sol.value)
    return np.asarray(sol.value), np.asarray(jnp.log(v + 1e-3 * jnp.max(v)))
