"""Participating media: coefficients per point and per wavelength, bounds, majorants."""

from ._atmosphere import ExponentialAtmosphere as ExponentialAtmosphere
from ._atmosphere import LayeredAtmosphere as LayeredAtmosphere
from ._base import AbstractDensityMedium as AbstractDensityMedium
from ._base import AbstractMedium as AbstractMedium
from ._grid import Grid as Grid
from ._homogeneous import Homogeneous as Homogeneous
from ._nebula import BipolarNebula as BipolarNebula
from ._nebula import EllipsoidalShell as EllipsoidalShell
from ._nebula import SphericalShell as SphericalShell
from ._nebula import rotation_zyz as rotation_zyz
from ._particles import Particles as Particles
from ._particles import erf_difference as erf_difference
from ._sum import Sum as Sum
