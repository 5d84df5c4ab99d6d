"""Mixtures of phase functions: the sigma_s-weighted phase function of a multi-species medium."""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
from jaxtyping import Array

from .._checks import as_float_array, check_nonnegative
from ._base import AbstractPhaseFunction
from ._isotropic import _as_float


def _normalise(weights):
    """Normalise along axis 0; a column that sums to 0 gets equal weights (gradient-safe)."""
    total = jnp.sum(weights, axis=0, keepdims=True)
    ok = total > 0
    safe = jnp.where(ok, total, 1.0)
    return jnp.where(ok, weights / safe, 1.0 / weights.shape[0])


def _flatten(components, w):
    """Expand nested mixtures: ``w_k sum_j v_kj p_kj`` -> components ``p_kj``, weights ``w_k v_kj``.

    ``w`` is normalised, so the flattened weights are normalised too.
    """
    n_wl = {x.shape[1] for x in [w] + [c.weights for c in components if isinstance(c, Mixture)]
            if x.ndim == 2}
    if len(n_wl) > 1:
        raise ValueError(f"Mixture: nested mixtures have different numbers of wavelengths {n_wl}.")
    two_d = bool(n_wl)
    shape = (n_wl.pop(),) if two_d else ()
    out_c, out_w = [], []
    for k, c in enumerate(components):
        wk = jnp.broadcast_to(w[k], shape)  # () or (n_wl,)
        if isinstance(c, Mixture):
            v = c.weights if c.weights.ndim == 2 or not two_d else c.weights[:, None]
            out_c.extend(c.components)
            out_w.append(v * wk[None])
        else:
            out_c.append(c)
            out_w.append(wk[None])
    return tuple(out_c), jnp.concatenate(out_w, axis=0)


class Mixture(AbstractPhaseFunction):
    """``p = sum_k w_k p_k``: the phase function of a mix of scatterers.

    ``weights`` has shape ``(n_components,)`` or ``(n_components, n_wavelengths)``; typically the
    scattering coefficients sigma_s of each component (per wavelength), since the phase function
    of a mix is the sigma_s-weighted mix. The weights are normalised here (a wavelength whose
    weights all vanish gets equal weights); :attr:`weights` holds the normalised values.

    Shapes with 2-D weights: :meth:`eval` returns ``cos_theta.shape + (n_wavelengths,)`` and
    :meth:`legendre` returns ``(n_wavelengths, n)`` (:attr:`mean_cosine`: ``(n_wavelengths,)``).

    Sampling needs one direction for all wavelengths, so :meth:`sample_cos_theta` draws from the
    mixture with the wavelength-averaged normalised weights ``wbar`` (one uniform, split into
    consecutive intervals of length ``wbar_k``, as :class:`DoubleHG` does), and :meth:`pdf` is the
    density of *that* distribution, ``sum_k wbar_k p_k``. With 1-D weights ``pdf == eval``; with
    2-D weights a Monte Carlo estimator weights a sample by ``eval(mu) / pdf(mu)`` per
    wavelength. A component that is itself a Mixture is flattened into its own components (with
    the product weights), so :attr:`components` then lists the leaves.
    """

    components: tuple[AbstractPhaseFunction, ...]
    weights: Array  # normalised, (n_components,) or (n_components, n_wavelengths)

    def __init__(self, components: Sequence[AbstractPhaseFunction], weights):
        components = tuple(components)
        if len(components) == 0:
            raise ValueError("Mixture.components is empty; allowed: one or more phase functions.")
        for i, c in enumerate(components):
            if not isinstance(c, AbstractPhaseFunction):
                raise TypeError(
                    f"Mixture.components[{i}] is a {type(c).__name__}; "
                    f"allowed: AbstractPhaseFunction instances."
                )
        w = as_float_array("Mixture.weights", weights, ndim=(1, 2))
        if w.shape[0] != len(components):
            raise ValueError(
                f"Mixture.weights has shape {tuple(w.shape)}; its first axis must have length "
                f"{len(components)} (one weight per component)."
            )
        w = check_nonnegative("Mixture.weights", w)
        w = _normalise(w)
        if any(isinstance(c, Mixture) for c in components):
            components, w = _flatten(components, w)
        self.components = components
        self.weights = w

    @property
    def sampling_weights(self):
        """The normalised, wavelength-averaged weights ``wbar`` used by sampling and :meth:`pdf`."""
        return self.weights if self.weights.ndim == 1 else jnp.mean(self.weights, axis=1)

    def _component_values(self, mu):
        return jnp.stack([c.eval(mu) for c in self.components])  # (n_components, *mu.shape)

    def eval(self, cos_theta):
        vals = self._component_values(_as_float(cos_theta))
        if self.weights.ndim == 1:
            return jnp.tensordot(self.weights, vals, axes=1)
        return jnp.einsum("k...,kw->...w", vals, self.weights)

    def pdf(self, cos_theta):
        """Density [1/sr] actually sampled: the mix with the wavelength-averaged weights."""
        vals = self._component_values(_as_float(cos_theta))
        return jnp.tensordot(self.sampling_weights, vals, axes=1)

    def sample_cos_theta(self, u):
        u = _as_float(u)
        wbar = self.sampling_weights
        cum = jnp.cumsum(wbar)
        cum = cum / cum[-1]  # last edge exactly 1; zero-weight tails get empty intervals
        lo = jnp.concatenate([jnp.zeros((1,), cum.dtype), cum[:-1]])
        width = cum - lo
        edges = lo[1:].reshape((1,) * u.ndim + (-1,))  # explicit rank: no implicit promotion
        k = jnp.sum(u[..., None] >= edges, axis=-1)  # index of the interval holding u
        mus = []
        for i, c in enumerate(self.components):
            ok = width[i] > 0
            ui = jnp.where(ok, (u - lo[i]) / jnp.where(ok, width[i], 1.0), 0.0)
            mus.append(c.sample_cos_theta(jnp.clip(ui, 0.0, 1.0)))
        mus = jnp.stack(mus, axis=-1)
        return jnp.take_along_axis(mus, k[..., None], axis=-1)[..., 0]

    def legendre(self, n: int):
        chis = jnp.stack([c.legendre(n) for c in self.components])  # (n_components, n)
        if self.weights.ndim == 1:
            return self.weights @ chis
        return jnp.einsum("kw,kl->wl", self.weights, chis)

    @property
    def mean_cosine(self):
        return self.legendre(2)[..., 1]


def mix(phases: Sequence[AbstractPhaseFunction], weights) -> AbstractPhaseFunction:
    """The weighted mix of ``phases``; a single phase function is returned unchanged (no cost).

    ``weights``: as for :class:`Mixture` (ignored, apart from its shape, for one component).
    """
    phases = tuple(phases)
    if len(phases) == 1:
        if not isinstance(phases[0], AbstractPhaseFunction):
            raise TypeError(f"mix: phases[0] is a {type(phases[0]).__name__}; "
                            f"allowed: AbstractPhaseFunction instances.")
        return phases[0]
    return Mixture(phases, weights)
