"""A scene: media, lights, an optional opaque surface, and its wavelengths."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .lights import AbstractLight, EnvironmentLight
from .media import AbstractMedium, Sum
from .surfaces import AbstractSurface


class Scene(eqx.Module):
    """``media`` combine into one medium (a :class:`~pmastro.media.Sum` when several).

    Absent terms are absent: no media -> vacuum; no surface -> rays escape; lights only those
    given. ``wavelengths_nm`` label the spectral axis (length = the media's n_wavelengths or 1).
    """

    medium: AbstractMedium | None
    lights: tuple[AbstractLight, ...]
    surface: AbstractSurface | None
    wavelengths: tuple[float, ...] = eqx.field(static=True)

    def __init__(self, media=(), lights=(), surface=None, wavelengths_nm=(550.0,)):
        if isinstance(media, AbstractMedium):
            media = (media,)
        media = tuple(media)
        if not all(isinstance(m, AbstractMedium) for m in media):
            raise TypeError("Scene.media must be media (AbstractMedium instances).")
        self.medium = None if not media else (media[0] if len(media) == 1 else Sum(*media))
        lights = (lights,) if isinstance(lights, AbstractLight) else tuple(lights)
        if not all(isinstance(li, AbstractLight) for li in lights):
            raise TypeError("Scene.lights must be lights (AbstractLight instances).")
        self.lights = lights
        if surface is not None and not isinstance(surface, AbstractSurface):
            raise TypeError("Scene.surface must be an AbstractSurface or None.")
        self.surface = surface
        wl = np.atleast_1d(np.asarray(wavelengths_nm, dtype=float))  # static: eager numpy
        if wl.ndim != 1 or not np.all(np.isfinite(wl)) or np.any(wl <= 0):
            raise ValueError(f"Scene.wavelengths_nm={wl.tolist()} is not allowed: a list of "
                             "finite wavelengths > 0 [nm].")
        self.wavelengths = tuple(float(v) for v in wl)
        n = self.medium.n_wavelengths if self.medium is not None else 1
        if n not in (1, wl.size):
            raise ValueError(
                f"Scene.wavelengths_nm has {wl.size} entries but the media have {n} wavelengths."
            )

    @property
    def wavelengths_nm(self) -> np.ndarray:
        return np.asarray(self.wavelengths)

    @property
    def n_wavelengths(self) -> int:
        return len(self.wavelengths)

    @property
    def delta_lights(self):
        return tuple(li for li in self.lights if li.is_delta)

    @property
    def environment(self):
        env = [li for li in self.lights if isinstance(li, EnvironmentLight)]
        return env[0] if env else None

    def spectrum(self, v):
        return v * jnp.ones((self.n_wavelengths,), v.dtype)
