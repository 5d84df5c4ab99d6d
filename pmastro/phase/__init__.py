"""Phase functions: probability densities on the sphere of scattered directions [1/sr]."""

from ._base import AbstractPhaseFunction as AbstractPhaseFunction
from ._hg import DoubleHG as DoubleHG
from ._hg import HenyeyGreenstein as HenyeyGreenstein
from ._isotropic import Isotropic as Isotropic
from ._mixture import Mixture as Mixture
from ._mixture import mix as mix
from ._rayleigh import Rayleigh as Rayleigh

__all__ = ["AbstractPhaseFunction", "Isotropic", "Rayleigh", "HenyeyGreenstein", "DoubleHG",
           "Mixture", "mix"]
