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


def ray_offset(x):
    """Distance to push a secondary ray off a surface: well above float rounding at ``|x|``
    (2e-5 relative: 128 m on an Earth-sized planet in float32, where one ulp is 0.5 m)."""
    import jax.numpy as jnp

    return 1e-6 + 2e-5 * jnp.max(jnp.abs(x))
