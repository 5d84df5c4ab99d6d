"""Array type aliases used in annotations (documentation only; not checked at run time)."""

from jaxtyping import Array, Float

Scalar = Float[Array, ""]
Point = Float[Array, "3"]
Direction = Float[Array, "3"]
Spectrum = Float[Array, "n_wavelengths"]
