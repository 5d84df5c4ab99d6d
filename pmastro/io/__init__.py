"""File output and input at the edge of pmastro: eager NumPy, never imported by the core.

Writes are atomic (a temporary file in the same directory, fsynced, then ``os.replace``), so an
interrupted or failed write never leaves a partial file.
"""

from ._atomic import atomic_path as atomic_path
from ._atomic import atomic_save_npy as atomic_save_npy
from ._atomic import atomic_write as atomic_write
from ._exr import DEFAULT_UNITS as DEFAULT_UNITS
from ._exr import read_exr as read_exr
from ._exr import read_spectral_exr as read_spectral_exr
from ._exr import spectral_channel_names as spectral_channel_names
from ._exr import write_exr as write_exr
from ._exr import write_spectral_exr as write_spectral_exr
