"""Ray geometry: box, sphere and slab intersections, orthonormal frames.

All functions act on one ray (``origin``, ``direction`` of shape (3,)); vmap over rays.
Directions need not be normalised for the intersection routines, but distances are then in
units of ``|direction|``; the transport code always passes unit directions.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["intersect_box", "intersect_sphere", "intersect_slab", "orthonormal_basis",
           "direction_from_cos"]


def _safe_inv(d):
    # 1/d with a signed huge value for d == 0 (a ray parallel to a face), gradient-safe.
    tiny = jnp.finfo(d.dtype).tiny
    safe = jnp.where(jnp.abs(d) > tiny, d, jnp.where(d >= 0, tiny, -tiny))
    return 1.0 / safe


def intersect_box(origin, direction, lo, hi):
    """Slab test. Returns ``(t0, t1)``; the ray overlaps the box iff ``t0 < t1``.

    ``t0`` is clipped at 0 (only the forward half-line counts).
    """
    inv = _safe_inv(direction)
    ta = (lo - origin) * inv
    tb = (hi - origin) * inv
    tmin = jnp.minimum(ta, tb)
    tmax = jnp.maximum(ta, tb)
    t0 = jnp.maximum(jnp.max(tmin), 0.0)
    t1 = jnp.min(tmax)
    return t0, jnp.maximum(t1, t0)


def intersect_sphere(origin, direction, center, radius):
    """Forward overlap ``(t0, t1)`` of a ray with a ball; ``t0 == t1`` if it misses.

    Uses the numerically stable form of the quadratic roots (no cancellation for rays that start
    far away or graze the sphere). ``direction`` must be unit length.
    """
    oc = origin - center
    b = jnp.dot(oc, direction)
    # discriminant via the perpendicular distance: avoids |oc|^2 - b^2 cancellation
    perp = oc - b * direction
    disc = radius**2 - jnp.dot(perp, perp)
    hit = disc > 0
    sq = jnp.sqrt(jnp.where(hit, disc, 1.0))
    q = -b - jnp.where(b >= 0, sq, -sq)
    # roots: q and c/q with c = |oc|^2 - r^2
    c = jnp.dot(oc, oc) - radius**2
    q_safe = jnp.where(jnp.abs(q) > 0, q, 1.0)
    r1 = q
    r2 = jnp.where(jnp.abs(q) > 0, c / q_safe, 0.0)
    ta = jnp.minimum(r1, r2)
    tb = jnp.maximum(r1, r2)
    t0 = jnp.maximum(ta, 0.0)
    t1 = jnp.maximum(tb, t0)
    t0 = jnp.where(hit, t0, 0.0)
    t1 = jnp.where(hit, t1, 0.0)
    return t0, t1


def intersect_slab(origin, direction, z0, z1):
    """Forward overlap of a ray with the slab ``z0 <= z <= z1`` (infinite in x and y)."""
    dz = direction[2]
    inv = _safe_inv(dz)
    ta = (z0 - origin[2]) * inv
    tb = (z1 - origin[2]) * inv
    inside = (origin[2] >= z0) & (origin[2] <= z1)
    parallel = jnp.abs(dz) <= jnp.finfo(dz.dtype).tiny
    big = jnp.asarray(jnp.finfo(dz.dtype).max, dz.dtype)
    tmin = jnp.where(parallel, jnp.where(inside, 0.0, big), jnp.minimum(ta, tb))
    tmax = jnp.where(parallel, jnp.where(inside, big, 0.0), jnp.maximum(ta, tb))
    t0 = jnp.maximum(tmin, 0.0)
    return t0, jnp.maximum(tmax, t0)


def orthonormal_basis(n):
    """Two unit vectors ``(s, t)`` with ``(s, t, n)`` right-handed and orthonormal.

    Branchless construction of Duff et al. (2017), "Building an orthonormal basis, revisited",
    JCGT 6(1); stable for every unit ``n``.
    """
    sign = jnp.where(n[2] >= 0, 1.0, -1.0).astype(n.dtype)
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    s = jnp.stack([1.0 + sign * n[0] ** 2 * a, sign * b, -sign * n[0]])
    t = jnp.stack([b, sign + n[1] ** 2 * a, -n[1]])
    return s, t


def direction_from_cos(axis, cos_theta, phi):
    """Unit vector at polar angle ``acos(cos_theta)`` from ``axis`` and azimuth ``phi``."""
    s, t = orthonormal_basis(axis)
    sin_theta = jnp.sqrt(jnp.clip(1.0 - cos_theta**2, 0.0, 1.0))
    return sin_theta * (jnp.cos(phi) * s + jnp.sin(phi) * t) + cos_theta * axis
