"""Transmittance estimators, one interface:
``estimator(medium, origin, direction, t_max, key=None) -> Transmittance(T, truncated, lookups)``.
"""

from ._base import AbstractDeterministicEstimator as AbstractDeterministicEstimator
from ._base import AbstractTransmittanceEstimator as AbstractTransmittanceEstimator
from ._base import Transmittance as Transmittance
from ._deterministic import Exact as Exact
from ._deterministic import GaussLegendre as GaussLegendre
from ._deterministic import RayMarching as RayMarching
from ._tracking import DeltaTracking as DeltaTracking
from ._tracking import FreeFlight as FreeFlight
from ._tracking import RatioTracking as RatioTracking
from ._tracking import ResidualRatioTracking as ResidualRatioTracking
from ._tracking import sample_free_flight as sample_free_flight
