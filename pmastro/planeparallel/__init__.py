"""Plane-parallel multiple scattering: discrete ordinates in JAX, with atmospheric-correction terms.

See :func:`solve` (one column; vmap over wavelengths and geometries), :class:`Layers`,
:class:`Solution`, and :mod:`pmastro.planeparallel._atmosphere` for Rayleigh + aerosol models.
"""

from ._api import Layers as Layers
from ._api import Solution as Solution
from ._api import layers_from_components as layers_from_components
from ._api import solve as solve
from ._api import solve_converged as solve_converged
from ._api import solve_ladder as solve_ladder

__all__ = ["Layers", "Solution", "solve", "solve_converged", "solve_ladder",
           "layers_from_components"]

from ._atmosphere import Atmosphere as Atmosphere  # noqa: E402

__all__ += ["Atmosphere"]
