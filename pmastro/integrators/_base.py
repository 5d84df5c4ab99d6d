from __future__ import annotations

import abc

import equinox as eqx


class AbstractIntegrator(eqx.Module):
    """``radiance(scene, origin, direction, key, prepared) -> spectrum`` for one camera ray.

    ``prepare(scene)`` builds what is shared by all rays of one render (e.g. a shadow
    transmittance volume); it is differentiable and runs once per render.
    """

    deterministic = True

    def check(self, scene) -> None:
        """Raise TypeError if the scene lacks what this integrator needs."""

    def prepare(self, scene):
        return None

    def prepare_key(self):
        """A hashable value that is equal whenever ``prepare`` gives the same output (so a
        caller comparing settings can build it once); by default the whole integrator."""
        return repr(self)

    @abc.abstractmethod
    def radiance(self, scene, origin, direction, key, prepared): ...


def surface_distance(scene, origin, direction):
    import jax.numpy as jnp

    if scene.surface is None:
        return jnp.asarray(jnp.inf, origin.dtype)
    return scene.surface.intersect(origin, direction)


def surface_visible(scene, x, wi, dist):
    """Whether the scene's surface leaves the segment from ``x`` to ``x + dist wi`` open
    (``True`` without a surface).

    The test starts at ``x`` itself, not pushed along ``wi``: a medium point is not on the
    surface, and a surface point is pushed off along its normal before its shadow rays
    (``ray_offset``). The surfaces' ``intersect`` ignores hits behind the origin, and spheres
    hits from inside. Starting where the medium's own ``segment`` starts keeps the two
    decisions the same for a grazing ray. Example: a planet that is both the surface and the
    atmosphere's ground. Pushed 128 m toward a sun 0.3 deg below the horizon in float32, shadow
    rays from 85 m up that graze the planet within float32 rounding missed it while the
    atmosphere's ground test from the point hit it; the shadow's optical depth then stopped at
    the ground, and up to 0.034 of the light came through where float64 gives at most 1.2e-5
    (tests/render/test_sky.py)."""
    import jax.numpy as jnp

    if scene.surface is None:
        return jnp.asarray(True)
    return scene.surface.intersect(x, wi) >= dist


RAY_OFFSET_ULPS = 8


def ray_offset(x, ref=None):
    """Distance to push a ray off a surface at ``x``: ``RAY_OFFSET_ULPS`` units of rounding of
    the largest coordinate of ``x`` and ``ref`` (the origin of the ray that found ``x``, whose
    rounding ``x = ref + t d`` inherits), in ``x``'s precision, and at least that many of 1.
    On an Earth-sized planet seen from 1.5e7 m, 14 m in float32 (one ulp is 0.5-1 m there),
    3e-8 m in float64. (It was 2e-5 relative in either precision, 128 m on the planet: the path
    tracer's surface shadow rays then missed the air below 128 m.)"""
    import jax.numpy as jnp

    scale = jnp.max(jnp.abs(x))
    if ref is not None:
        scale = jnp.maximum(scale, jnp.max(jnp.abs(ref)))
    return RAY_OFFSET_ULPS * jnp.finfo(x.dtype).eps * (1.0 + scale)


def equiangular_frame(origin, direction, position, t0, t1):
    """Equiangular parametrisation of the ray ``origin + t direction`` about a point
    ``position`` (Kulla & Fajardo 2012): ``(tc, b, theta0, theta1)`` with ``tc`` the distance of
    closest approach, ``b`` its distance from the point and ``t = tc + b tan(theta)`` mapping
    ``[theta0, theta1]`` onto ``[t0, t1]``; the density uniform in theta is
    ``b / ((theta1 - theta0) (b^2 + (t - tc)^2))``."""
    import jax.numpy as jnp

    tc = jnp.dot(position - origin, direction)
    perp = origin + tc * direction - position
    b = jnp.sqrt(jnp.maximum(jnp.dot(perp, perp), 1e-24))
    return tc, b, jnp.arctan((t0 - tc) / b), jnp.arctan((t1 - tc) / b)
