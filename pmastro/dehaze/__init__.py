"""Dehazing satellite imagery: estimate the Rayleigh + aerosol atmosphere from the image and
invert it per pixel to surface reflectance, with uncertainty.

- :mod:`._sensors`: sensors and bands from ``models/sensors/*.toml`` (:func:`load_sensor`).
- :mod:`._model`: forward model ``rho_toa = rho_path + T rho_s / (1 - S rho_s)`` from the
  plane-parallel terms, a differentiable lookup table (:func:`build_lut`), per-pixel inversion.
- :mod:`._estimate`: atmosphere (AOD550, Angstrom exponent) from the image's dark objects:
  optimistix MAP fit; the 2-D posterior by deterministic grid quadrature (or emcee).
- :mod:`._peers`: dark-object subtraction and the dark channel prior.
- :mod:`._io`: GeoTIFF / PNG / JPEG / EXR, Landsat MTL, angle JSON.
"""

from ._estimate import AtmospherePosterior as AtmospherePosterior
from ._estimate import DarkStats as DarkStats
from ._estimate import Prior as Prior
from ._estimate import dark_statistics as dark_statistics
from ._estimate import estimate_atmosphere as estimate_atmosphere
from ._estimate import grid_posterior as grid_posterior
from ._estimate import log_posterior as log_posterior
from ._estimate import terms_covariance as terms_covariance
from ._model import AEROSOL_TYPES as AEROSOL_TYPES
from ._model import AerosolType as AerosolType
from ._model import Terms as Terms
from ._model import TermsLUT as TermsLUT
from ._model import band_integrated_terms as band_integrated_terms
from ._model import build_lut as build_lut
from ._model import check_geometry as check_geometry
from ._model import direct_terms as direct_terms
from ._model import forward as forward
from ._model import invert as invert
from ._model import invert_with_uncertainty as invert_with_uncertainty
from ._peers import dark_channel_prior as dark_channel_prior
from ._peers import dark_object_subtraction as dark_object_subtraction
from ._pipeline import dehaze as dehaze
from ._sensors import Band as Band
from ._sensors import Sensor as Sensor
from ._sensors import list_sensors as list_sensors
from ._sensors import load_sensor as load_sensor
