"""Integrators: emission-absorption, single scattering, volumetric path tracing."""

from ._base import AbstractIntegrator as AbstractIntegrator
from ._deterministic import EmissionAbsorption as EmissionAbsorption
from ._deterministic import SingleScattering as SingleScattering
from ._path import PathTracer as PathTracer
from ._path import SingleScatteringMC as SingleScatteringMC
from ._photon import PhotonMapBeam as PhotonMapBeam
from ._photon import PhotonMapKNN as PhotonMapKNN
from ._radiosity import VolumetricRadiosity as VolumetricRadiosity
