"""The medium interface.

A medium gives, at one point ``x`` (shape (3,)), coefficients per wavelength (shape
``(n_wavelengths,)``): extinction ``sigma_t`` [1/m], scattering ``sigma_s`` [1/m], the phase
function there, and the emission where it emits [W m^-3 sr^-1 nm^-1]. For tracking it gives a
piecewise-constant majorant (and minorant) of ``sigma_t`` along a ray.

Static facts (``scatters``, ``emits``, ``has_exact_optical_depth``) are Python booleans fixed by
the tree structure, so ``jit`` specialises on them and a medium without scattering never
evaluates in-scattering.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp

from ..geometry import intersect_box
from ..optics import Species
from ..phase import mix


class AbstractMedium(eqx.Module):
    """Base of every medium. Subclasses implement the abstract methods for one point."""

    @property
    @abc.abstractmethod
    def bounds(self):
        """Axis-aligned box ``[[xlo, ylo, zlo], [xhi, yhi, zhi]]`` outside which sigma_t = 0."""

    @property
    @abc.abstractmethod
    def n_wavelengths(self) -> int: ...

    @property
    @abc.abstractmethod
    def scatters(self) -> bool: ...

    @property
    @abc.abstractmethod
    def emits(self) -> bool: ...

    has_exact_optical_depth = False
    """True where :meth:`optical_depth` is a closed form (not a quadrature)."""

    @abc.abstractmethod
    def sigma_t(self, x):
        """Extinction coefficient at one point [1/m], shape (n_wavelengths,)."""

    def sigma_s(self, x):
        """Scattering coefficient at one point [1/m]."""
        raise TypeError(f"{type(self).__name__} does not scatter: it has no sigma_s.")

    def phase_at(self, x):
        """The phase function at ``x`` (a mixture where several species scatter)."""
        raise TypeError(f"{type(self).__name__} does not scatter: it has no phase function.")

    def emission(self, x):
        """Emission coefficient at one point [W m^-3 sr^-1 nm^-1]."""
        raise TypeError(f"{type(self).__name__} does not emit.")

    def segment(self, origin, direction, t_max):
        """Part ``(t0, t1)`` of the ray ``origin + t direction``, ``0 <= t <= t_max``, that can
        hold medium. ``t0 == t1`` when it holds none."""
        lo, hi = self.bounds[0], self.bounds[1]
        t0, t1 = intersect_box(origin, direction, lo, hi)
        t1 = jnp.minimum(t1, t_max)
        t0 = jnp.minimum(t0, t1)
        return t0, t1

    @abc.abstractmethod
    def majorant_at(self, origin, direction, t, t_end):
        """Piecewise-constant bounds of sigma_t on the ray from ``t`` on.

        Returns ``(majorant, minorant, t_next)``: for every ``s`` in ``[t, min(t_next, t_end))``,
        ``minorant <= sigma_t(origin + s direction) <= majorant`` (per wavelength), with
        ``t < t_next``. Tracking calls it again at ``t_next``.
        """

    def optical_depth(self, origin, direction, t0, t1):
        """Closed-form optical depth of ``[t0, t1]``; only where ``has_exact_optical_depth``."""
        raise TypeError(
            f"{type(self).__name__} has no closed-form optical depth; use a Quadrature or "
            "RayMarching estimator."
        )


def _cross_sections(species: tuple[Species, ...]):
    return jnp.stack([jnp.atleast_1d(s.cross_section) for s in species])  # [n_sp, n_wl]


class AbstractDensityMedium(AbstractMedium):
    """A medium made of species whose densities vary in space.

    ``sigma_t(x) = sum_k density_k(x) * cross_section_k``; the phase function is the
    sigma_s-weighted mixture of the scattering species' phase functions; emission is
    ``sum_k emission_k * density_k(x) ** emission_power_k``.
    """

    species: eqx.AbstractVar[tuple[Species, ...]]

    @abc.abstractmethod
    def densities(self, x):
        """Densities of the species at one point, shape (n_species,)."""

    @abc.abstractmethod
    def density_range(self, origin, direction, t0, t1):
        """``(dmax, dmin)``: bounds of each species' density on the segment ``[t0, t1]``."""

    @property
    def n_wavelengths(self) -> int:
        return max(jnp.atleast_1d(s.cross_section).shape[0] for s in self.species)

    @property
    def scatters(self) -> bool:
        return any(s.scatters for s in self.species)

    @property
    def emits(self) -> bool:
        return any(s.emits for s in self.species)

    def _xs(self):
        n = self.n_wavelengths
        return jnp.stack(
            [jnp.broadcast_to(jnp.atleast_1d(s.cross_section), (n,)) for s in self.species]
        )

    def _coefficients(self, d):
        return jnp.sum(d[:, None] * self._xs(), axis=0)

    def sigma_t(self, x):
        return self._coefficients(self.densities(x))

    def _scattering_parts(self, d):
        n = self.n_wavelengths
        parts = []
        for k, s in enumerate(self.species):
            if s.scatters:
                parts.append(s.sigma_s(d[k]) * jnp.ones((n,), d.dtype))
        return parts

    def sigma_s(self, x):
        if not self.scatters:
            return super().sigma_s(x)
        return sum(self._scattering_parts(self.densities(x)))

    def phase_at(self, x):
        if not self.scatters:
            return super().phase_at(x)
        phases = tuple(s.phase for s in self.species if s.scatters)
        if len(phases) == 1:
            return phases[0]
        weights = jnp.stack(self._scattering_parts(self.densities(x)))
        return mix(phases, weights)

    def emission(self, x):
        if not self.emits:
            return super().emission(x)
        d = self.densities(x)
        n = self.n_wavelengths
        return sum(
            s.emission_at(d[k]) * jnp.ones((n,), d.dtype)
            for k, s in enumerate(self.species)
            if s.emits
        )

    def piece_length(self):
        """Length of the majorant pieces along a ray (None: one piece per segment).

        Analytic fields return a length over which their density changes by a moderate factor,
        so that per-piece bounds from :meth:`density_range` are tight."""
        return None

    def majorant_at(self, origin, direction, t, t_end):
        ell = self.piece_length()
        t_next = t_end if ell is None else jnp.minimum(t + ell, t_end)
        t_next = jnp.maximum(t_next, t)
        dmax, dmin = self.density_range(origin, direction, t, t_next)
        xs = self._xs()
        return (jnp.sum(dmax[:, None] * xs, axis=0), jnp.sum(dmin[:, None] * xs, axis=0),
                t_next)


def inside_box(x, box):
    """Whether ``x`` is in the closed box, with a tolerance of 1e-6 of its size so that points
    that ray rounding puts just outside a face still count (the segment says they are in)."""
    size = jnp.where(jnp.isfinite(box[1] - box[0]), box[1] - box[0], 0.0)
    tol = 1e-6 * size
    return jnp.all((x >= box[0] - tol) & (x <= box[1] + tol))
