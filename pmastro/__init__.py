"""pmastro: differentiable light transport in participating media, in JAX.

Subpackages: :mod:`pmastro.optics` (cross-sections, species), :mod:`pmastro.phase`,
:mod:`pmastro.media`, :mod:`pmastro.transmittance`, :mod:`pmastro.geometry`, :mod:`pmastro.io`.
"""

from . import geometry, media, optics, phase, transmittance

__all__ = ["geometry", "media", "optics", "phase", "transmittance"]
__version__ = "0.1.0"
