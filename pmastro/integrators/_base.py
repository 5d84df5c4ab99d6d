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

    @abc.abstractmethod
    def radiance(self, scene, origin, direction, key, prepared): ...


def surface_distance(scene, origin, direction):
    import jax.numpy as jnp

    if scene.surface is None:
        return jnp.asarray(jnp.inf, origin.dtype)
    return scene.surface.intersect(origin, direction)
