"""Bad input gets a ValueError naming the field, the value and what is allowed."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pmastro import media, optics, phase

BOX = [[-1, -1, -1], [1, 1, 1]]


def test_negative_coefficients():
    with pytest.raises(ValueError, match=r"Homogeneous\.sigma_t=-0\.5.*>= 0"):
        media.Homogeneous(-0.5)
    with pytest.raises(ValueError, match=r"Grid\.sigma_t.*>= 0"):
        media.Grid(np.ones((2, 2, 2)), BOX, sigma_t=-1.0)
    with pytest.raises(ValueError, match=r"Homogeneous\.emission.*>= 0"):
        media.Homogeneous(1.0, emission=-2.0)


def test_negative_densities():
    d = np.ones((3, 3, 3))
    d[1, 2, 0] = -0.25
    with pytest.raises(ValueError, match=r"Grid\.density=-0\.25 at index \(1, 2, 0\).*>= 0"):
        media.Grid(d, BOX, sigma_t=1.0)
    with pytest.raises(ValueError, match=r"Particles\.weights.*>= 0"):
        media.Particles([[0, 0, 0]], [0.1], [-1.0], sigma_t=1.0)
    with pytest.raises(ValueError, match=r"SphericalShell\.peak.*>= 0"):
        media.SphericalShell(0.5, 0.1, -1.0, sigma_t=1.0)
    with pytest.raises(ValueError, match=r"LayeredAtmosphere\.densities.*>= 0"):
        media.LayeredAtmosphere(optics.Species(1.0), [0.0, 1.0], [[-1.0]])
    with pytest.raises(ValueError, match=r"ExponentialAtmosphere\.surface_densities.*>= 0"):
        media.ExponentialAtmosphere(optics.Species(1.0), -1.0, 8000.0)


@pytest.mark.parametrize("g", [1.0, -1.0, 1.5, float("nan")])
def test_g_outside_open_interval(g):
    with pytest.raises(ValueError, match=r"HenyeyGreenstein\.g"):
        phase.HenyeyGreenstein(g)


def test_grid_must_be_3d():
    with pytest.raises(ValueError, match=r"Grid\.density must be a 3-D array.*\(4, 4\)"):
        media.Grid(np.ones((4, 4)), BOX, sigma_t=1.0)


def test_nan_in_grid():
    d = np.ones((3, 3, 3))
    d[0, 1, 2] = np.nan
    with pytest.raises(ValueError, match=r"Grid\.density=nan at index \(0, 1, 2\).*finite"):
        media.Grid(d, BOX, sigma_t=1.0)


@pytest.mark.parametrize("wl", [0.0, -550.0])
def test_wavelength_not_positive(wl):
    with pytest.raises(ValueError, match=r"wavelength_nm.*> 0"):
        optics.rayleigh_cross_section([400.0, wl])
    with pytest.raises(ValueError, match=r"wavelength_nm.*> 0"):
        optics.rayleigh_optical_depth(wl)


def test_inverted_bounds():
    with pytest.raises(ValueError, match=r"Grid\.bounds is inverted or empty along y"):
        media.Grid(np.ones((2, 2, 2)), [[-1, 1, -1], [1, -1, 1]], sigma_t=1.0)
    with pytest.raises(ValueError, match=r"Homogeneous\.bounds.*lo < hi"):
        media.Homogeneous(1.0, bounds=[[0, 0, 0], [0, 1, 1]])
    with pytest.raises(ValueError, match=r"LayeredAtmosphere\.z_edges must be strictly increasing"):
        media.LayeredAtmosphere(optics.Species(1.0), [1.0, 0.0], [[1.0]])


@pytest.mark.parametrize("albedo", [1.2, -0.1])
def test_albedo_outside_unit_interval(albedo):
    with pytest.raises(ValueError, match=r"Homogeneous\.albedo.*\[0\.0, 1\.0\]"):
        media.Homogeneous(1.0, albedo, phase.Isotropic())
    with pytest.raises(ValueError, match=r"albedo"):
        optics.Species(1.0, albedo=albedo, phase=phase.Isotropic())


def test_scattering_needs_albedo_and_phase():
    with pytest.raises(TypeError, match="albedo= and phase="):
        media.Homogeneous(1.0, 0.5)


def test_traced_bad_value_is_reported_by_name_at_run_time():
    @jax.jit
    def f(g):
        return phase.HenyeyGreenstein(g).eval(jnp.asarray(0.3))

    assert np.isfinite(float(f(jnp.asarray(0.5))))
    with pytest.raises(Exception, match=r"HenyeyGreenstein\.g"):
        f(jnp.asarray(1.5)).block_until_ready()


def test_value_beyond_the_float_range_in_use_is_named():
    """In float32 a finite float64 input above 3.4e38 would become inf (NumPy only warns); it
    is refused by name instead. In float64 it is a valid number."""
    if jax.config.jax_enable_x64:
        m = media.EllipsoidalShell([1e40, 1.0, 1.0], 0.1, sigma_t=1.0)
        assert np.isfinite(np.asarray(m.semi_axes)).all()
        return
    with pytest.raises(ValueError, match=r"EllipsoidalShell\.semi_axes=.*2\.0*e\+39.*float32"):
        media.EllipsoidalShell([1.0, 2e39, 1.0], 0.1, sigma_t=1.0)
    with pytest.raises(ValueError, match=r"Homogeneous\.sigma_t=1e\+40.*float32"):
        media.Homogeneous(1e40)
