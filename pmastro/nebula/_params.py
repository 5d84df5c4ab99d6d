"""Free and fixed parameters, bounds and priors: a flat vector ``theta`` <-> a params dict."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Prior:
    """``kind``: "uniform" (flat inside the bounds) or "normal" (``mu``, ``sigma``, truncated
    to the bounds)."""

    kind: str = "uniform"
    mu: float = 0.0
    sigma: float = 1.0


@dataclass(frozen=True)
class Parameter:
    value: np.ndarray  # initial (free) or fixed value, of the parameter's shape
    lower: float = -np.inf
    upper: float = np.inf
    free: bool = True
    prior: Prior = field(default_factory=Prior)


class ParamSpace:
    """Maps the free parameters (flattened, in model order) to a full params dict.

    ``shapes``: the model's {name: shape}; ``params``: {name: Parameter} for every name.
    """

    def __init__(self, shapes: dict[str, tuple[int, ...]], params: dict[str, Parameter]):
        unknown = sorted(set(params) - set(shapes))
        if unknown:
            raise ValueError(f"unknown parameter {unknown[0]!r}; allowed: {sorted(shapes)}.")
        missing = sorted(set(shapes) - set(params))
        if missing:
            raise ValueError(f"parameter {missing[0]!r} has no value; give it one (free or "
                             "fixed).")
        self.shapes = dict(shapes)
        self.params = {}
        for name, shape in shapes.items():
            prm = params[name]
            v = np.broadcast_to(np.asarray(prm.value, float), shape).copy()
            if not prm.lower < prm.upper:
                raise ValueError(f"parameter {name!r}: bounds [{prm.lower}, {prm.upper}] are "
                                 "inverted or empty; allowed: lower < upper.")
            if prm.free and (np.any(v <= prm.lower) or np.any(v >= prm.upper)):
                raise ValueError(f"parameter {name!r}: initial value {v.ravel()[:4]} lies "
                                 f"outside its bounds ({prm.lower}, {prm.upper}).")
            self.params[name] = Parameter(v, prm.lower, prm.upper, prm.free, prm.prior)
        self.free_names = tuple(n for n in shapes if self.params[n].free)
        self.sizes = {n: int(np.prod(shapes[n], dtype=int)) for n in self.free_names}
        self.ndim = sum(self.sizes.values())
        self.lower = np.concatenate([np.full(self.sizes[n], self.params[n].lower)
                                     for n in self.free_names]) if self.ndim else np.zeros(0)
        self.upper = np.concatenate([np.full(self.sizes[n], self.params[n].upper)
                                     for n in self.free_names]) if self.ndim else np.zeros(0)

    @property
    def labels(self) -> list[str]:
        out = []
        for n in self.free_names:
            out += [n] if self.sizes[n] == 1 and self.shapes[n] == () else \
                [f"{n}[{i}]" for i in range(self.sizes[n])]
        return out

    def initial(self) -> np.ndarray:
        return self.pack({n: self.params[n].value for n in self.free_names})

    def pack(self, values: dict) -> np.ndarray:
        parts = [np.asarray(values[n], float).ravel() for n in self.free_names]
        return np.concatenate(parts) if parts else np.zeros(0)

    def unpack(self, theta) -> dict:
        out, i = {}, 0
        for n, shape in self.shapes.items():
            prm = self.params[n]
            if prm.free:
                k = self.sizes[n]
                out[n] = theta[i:i + k].reshape(shape)
                i += k
            else:
                out[n] = jnp.asarray(prm.value, dtype=jnp.result_type(theta))
        return out

    def log_prior(self, theta):
        """Log prior density up to a constant: 0 (uniform) or Gaussian terms inside the
        bounds; ``-inf`` outside (never NaN)."""
        lo = jnp.asarray(self.lower, theta.dtype)
        hi = jnp.asarray(self.upper, theta.dtype)
        inside = jnp.all((theta > lo) & (theta < hi))
        lp = jnp.zeros((), theta.dtype)
        i = 0
        for n in self.free_names:
            k = self.sizes[n]
            pr = self.params[n].prior
            if pr.kind == "normal":
                lp = lp - 0.5 * jnp.sum(((theta[i:i + k] - pr.mu) / pr.sigma) ** 2)
            i += k
        return jnp.where(inside, lp, -jnp.inf)

    def clip(self, theta):
        """``theta`` pulled strictly inside the bounds (to evaluate a model safely)."""
        lo = jnp.asarray(self.lower, theta.dtype)
        hi = jnp.asarray(self.upper, theta.dtype)
        span = jnp.where(jnp.isfinite(hi - lo), hi - lo, 1.0)
        eps = 1e-9 * span
        return jnp.clip(theta, lo + eps, hi - eps)

    def from_unbounded(self, u):
        """Bounded theta from an unconstrained u: a logistic map on each finite interval
        (LM then cannot leave the bounds); the identity where a bound is infinite."""
        lo = jnp.asarray(self.lower, u.dtype)
        hi = jnp.asarray(self.upper, u.dtype)
        fin = jnp.isfinite(lo) & jnp.isfinite(hi)
        span = jnp.where(fin, hi - lo, 1.0)
        base = jnp.where(fin, lo, 0.0)
        return jnp.where(fin, base + span * jax.nn.sigmoid(u), u)

    def to_unbounded(self, theta):
        theta = np.asarray(theta, float)
        fin = np.isfinite(self.lower) & np.isfinite(self.upper)
        span = np.where(fin, self.upper - self.lower, 1.0)
        x = np.clip((theta - np.where(fin, self.lower, 0.0)) / span, 1e-12, 1 - 1e-12)
        return np.where(fin, np.log(x) - np.log1p(-x), theta)
