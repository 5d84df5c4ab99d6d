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
    atmosphere's ground. Pushed 128 m toward a sun 0.3 deg below the horizon in float32, the
    shadow ray of a point 85 m up missed the planet while the atmosphere's ground test from the
    point hit it; the shadow's optical depth then stopped at the ground, and the transmittance
    came out 0.009 instead of ~5e-13 (tangent altitude 0.23 m, float64)."""
    import jax.numpy as jnp

    if scene.surface is None:
        return jnp.asarray(True)
    return scene.surface.intersect(x, wi) >= dist


def ray_offset(x):
    """Distance to push a secondary ray off a surface: well above float rounding at ``|x|``
    (2e-5 relative: 128 m on an Earth-sized planet in float32, where one ulp is 0.5 m)."""
    import jax.numpy as jnp

    return 1e-6 + 2e-5 * jnp.max(jnp.abs(x))
