from __future__ import annotations

import abc
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp


class Transmittance(NamedTuple):
    """What every estimator returns for one ray.

    ``T``: transmittance per wavelength; ``truncated``: True if a tracking loop stopped at its
    event cap before leaving the medium (the estimate is then biased; raise ``max_events``);
    ``lookups``: number of point evaluations of sigma_t spent (the cost unit of the benchmark).
    """

    T: jnp.ndarray
    truncated: jnp.ndarray
    lookups: jnp.ndarray


class AbstractTransmittanceEstimator(eqx.Module):
    """``estimator(medium, origin, direction, t_max, key=None) -> Transmittance``.

    Transmittance of the segment ``origin + t direction``, ``0 <= t <= t_max`` (unit
    ``direction``); only the part inside the medium's bounds is integrated.
    """

    @abc.abstractmethod
    def __call__(self, medium, origin, direction, t_max, key=None) -> Transmittance: ...


class AbstractDeterministicEstimator(AbstractTransmittanceEstimator):
    """Estimators that compute an optical depth and return ``exp(-tau)``."""

    @abc.abstractmethod
    def optical_depth(self, medium, origin, direction, t_max):
        """``(tau, lookups)`` for the segment."""

    def __call__(self, medium, origin, direction, t_max, key=None) -> Transmittance:
        tau, n = self.optical_depth(medium, origin, direction, jnp.asarray(t_max, origin.dtype))
        return Transmittance(jnp.exp(-tau), jnp.array(False), jnp.asarray(n, jnp.int32))
