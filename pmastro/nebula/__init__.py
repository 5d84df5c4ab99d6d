"""Nebula inversion: image models, fits (optimistix), posteriors (emcee) and mass.

The inference code sees only a pure ``params -> image`` function (DESIGN.md).
"""

from ._fit import FitResult as FitResult
from ._fit import Noise as Noise
from ._fit import fit_lm as fit_lm
from ._fit import fit_matrix_free as fit_matrix_free
from ._fit import fit_shell_to_voxel_views as fit_shell_to_voxel_views
from ._fit import make_log_likelihood as make_log_likelihood
from ._fit import make_residuals as make_residuals
from ._fit import regulariser as regulariser
from ._models import DENSITIES as DENSITIES
from ._models import AxisymmetricDensity as AxisymmetricDensity
from ._models import BipolarBarrelDensity as BipolarBarrelDensity
from ._models import BipolarDensity as BipolarDensity
from ._models import EllipsoidalShellDensity as EllipsoidalShellDensity
from ._models import EmissionImage as EmissionImage
from ._models import GaussianMixtureDensity as GaussianMixtureDensity
from ._models import RadialEmissionImage as RadialEmissionImage
from ._models import ReflectionImage as ReflectionImage
from ._models import SphericalShellDensity as SphericalShellDensity
from ._models import View as View
from ._models import VoxelImages as VoxelImages
from ._models import axis_camera as axis_camera
from ._models import gaussian_psf as gaussian_psf
from ._models import integrate_los as integrate_los
from ._models import smoothness as smoothness
from ._models import total_variation as total_variation
from ._params import Parameter as Parameter
from ._params import ParamSpace as ParamSpace
from ._params import Prior as Prior
from ._physics import halpha_emissivity as halpha_emissivity
from ._posterior import ChainTooShort as ChainTooShort
from ._posterior import autocorr as autocorr
from ._posterior import check_converged as check_converged
from ._posterior import initial_ball as initial_ball
from ._posterior import make_log_prob as make_log_prob
from ._posterior import per_walker as per_walker
from ._posterior import run_emcee as run_emcee
from ._posterior import summarise as summarise
from ._posterior import vectorized as vectorized
