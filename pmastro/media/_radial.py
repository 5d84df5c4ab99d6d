"""Radius range of a segment about a centre (used for analytic-field majorants)."""

from __future__ import annotations

import jax.numpy as jnp


def safe_norm(v):
    """|v| with a finite gradient at v = 0 (double where)."""
    sq = jnp.sum(v * v)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def radius_range(p, v, t0, t1):
    """``(rmin, rmax)`` of ``|p + t v|`` for ``t`` in ``[t0, t1]`` (``v`` need not be unit)."""
    vv = jnp.dot(v, v)
    tc = jnp.where(vv > 0, -jnp.dot(p, v) / jnp.where(vv > 0, vv, 1.0), t0)
    tc = jnp.clip(tc, t0, t1)
    rmin = safe_norm(p + tc * v)
    rmax = jnp.maximum(safe_norm(p + t0 * v), safe_norm(p + t1 * v))
    return rmin, rmax


def gaussian_profile_range(rmin, rmax, radius, width):
    """Max and min over ``r`` in ``[rmin, rmax]`` of ``exp(-(r - radius)^2 / (2 width^2))``."""
    r_star = jnp.clip(radius, rmin, rmax)
    hi = jnp.exp(-0.5 * ((r_star - radius) / width) ** 2)
    far = jnp.maximum(jnp.abs(rmin - radius), jnp.abs(rmax - radius))
    lo = jnp.exp(-0.5 * (far / width) ** 2)
    return hi, lo
