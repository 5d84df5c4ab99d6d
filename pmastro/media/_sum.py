from __future__ import annotations

import jax.numpy as jnp

from ..phase import mix
from ._base import AbstractMedium


class Sum(AbstractMedium):
    """Superposition of media (e.g. an analytic base plus grid detail).

    Coefficients add; the phase function is the sigma_s-weighted mixture of the scattering
    members' phase functions; majorants add and the piecewise bounds change wherever any
    member's do. Optical depth is closed form when every member's is.
    """

    media: tuple[AbstractMedium, ...]

    def __init__(self, *media):
        if len(media) == 1 and isinstance(media[0], (tuple, list)):
            media = tuple(media[0])
        if not media or not all(isinstance(m, AbstractMedium) for m in media):
            raise TypeError("Sum needs one or more media (AbstractMedium instances).")
        ns = {m.n_wavelengths for m in media}
        ns.discard(1)
        if len(ns) > 1:
            raise ValueError(
                "Sum: members have different numbers of wavelengths "
                f"{[m.n_wavelengths for m in media]}; allowed: equal, or 1 (grey)."
            )
        self.media = tuple(media)

    @property
    def has_exact_optical_depth(self) -> bool:  # type: ignore[override]
        return all(m.has_exact_optical_depth for m in self.media)

    @property
    def n_wavelengths(self) -> int:
        return max(m.n_wavelengths for m in self.media)

    @property
    def scatters(self) -> bool:
        return any(m.scatters for m in self.media)

    @property
    def emits(self) -> bool:
        return any(m.emits for m in self.media)

    @property
    def bounds(self):
        return jnp.stack([jnp.min(jnp.stack([m.bounds[0] for m in self.media]), axis=0),
                          jnp.max(jnp.stack([m.bounds[1] for m in self.media]), axis=0)])

    def segment(self, origin, direction, t_max):
        segs = [m.segment(origin, direction, t_max) for m in self.media]
        nonempty = jnp.stack([b > a for a, b in segs])
        t0s = jnp.stack([a for a, _ in segs])
        t1s = jnp.stack([b for _, b in segs])
        t0 = jnp.min(jnp.where(nonempty, t0s, jnp.inf))
        t1 = jnp.max(jnp.where(nonempty, t1s, -jnp.inf))
        any_ = jnp.any(nonempty)
        return jnp.where(any_, t0, 0.0), jnp.where(any_, t1, 0.0)

    def _spec(self, v):
        return v * jnp.ones((self.n_wavelengths,), v.dtype)

    def sigma_t(self, x):
        return sum(self._spec(m.sigma_t(x)) for m in self.media)

    def sigma_s(self, x):
        if not self.scatters:
            return super().sigma_s(x)
        return sum(self._spec(m.sigma_s(x)) for m in self.media if m.scatters)

    def phase_at(self, x):
        if not self.scatters:
            return super().phase_at(x)
        members = [m for m in self.media if m.scatters]
        if len(members) == 1:
            return members[0].phase_at(x)
        phases = tuple(m.phase_at(x) for m in members)
        weights = jnp.stack([self._spec(m.sigma_s(x)) for m in members])
        return mix(phases, weights)

    def emission(self, x):
        if not self.emits:
            return super().emission(x)
        return sum(self._spec(m.emission(x)) for m in self.media if m.emits)

    def majorant_at(self, origin, direction, t, t_end):
        maj = jnp.zeros((self.n_wavelengths,), origin.dtype)
        mino = jnp.zeros((self.n_wavelengths,), origin.dtype)
        t_next = jnp.asarray(t_end, origin.dtype)
        for m in self.media:
            a, b = m.segment(origin, direction, t_end)
            covers = (b > a) & (t >= a) & (t < b)
            ahead = (b > a) & (t < a)
            mj, mn, tn = m.majorant_at(origin, direction, jnp.maximum(t, a), jnp.minimum(b, t_end))
            maj = maj + jnp.where(covers, self._spec(mj), 0.0)
            mino = mino + jnp.where(covers, self._spec(mn), 0.0)
            # bounds change where a member starts, where its piece ends, or where it ends
            t_next = jnp.minimum(t_next, jnp.where(covers, jnp.minimum(tn, b),
                                                   jnp.where(ahead, a, t_next)))
        return maj, mino, jnp.maximum(t_next, t)

    def optical_depth(self, origin, direction, t0, t1):
        if not self.has_exact_optical_depth:
            return super().optical_depth(origin, direction, t0, t1)
        return sum(self._spec(m.optical_depth(origin, direction, t0, t1)) for m in self.media)
