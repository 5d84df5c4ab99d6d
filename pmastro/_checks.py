"""Eager validation of user input.

Every check names the field, the offending value and what is allowed, and raises
``ValueError`` (or ``TypeError``) *before* anything is traced. Inside a trace (a constructor
called under ``jit`` during a fit) the same condition becomes an ``eqx.error_if`` so that a bad
value is still reported by name when the computation runs.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _show(x) -> str:
    a = np.asarray(x)
    if a.size <= 6:
        return np.array2string(a, precision=6) if a.ndim else repr(a.item())
    return f"array of shape {a.shape}"


def _first_bad(x, bad) -> str:
    a = np.asarray(x)
    b = np.asarray(bad)
    if a.ndim == 0:
        return repr(a.item())
    idx = tuple(int(i) for i in np.argwhere(b)[0])
    return f"{a[idx].item()!r} at index {idx}" if a.size > 6 else _show(a)


def host_numeric(name: str, x):
    """``x`` as a NumPy array, refusing strings and non-numeric values by name."""
    if isinstance(x, (str, bytes)):
        raise TypeError(f"{name} must be a number or an array of numbers, got {x!r}.")
    try:
        a = np.asarray(x)
    except Exception as e:  # pragma: no cover - exotic inputs
        raise TypeError(f"{name} must be numeric, got {type(x).__name__}.") from e
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise TypeError(f"{name} must be numeric, got {x!r}.")
    return a


def _check_ndim(name: str, a, ndim):
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        if a.ndim not in allowed:
            raise ValueError(
                f"{name} must be {' or '.join(f'{d}-D' for d in allowed)}, "
                f"got shape {tuple(a.shape)}."
            )
    return a


def _check_fits(name: str, a, dtype):
    """Refuse finite values that the float ``dtype`` they are cast to cannot hold (a float64
    1e40 would become inf in float32, with only a NumPy warning)."""
    if np.issubdtype(a.dtype, np.complexfloating):
        a = a.real
    if (a.size == 0 or not np.issubdtype(dtype, np.floating)
            or not np.issubdtype(a.dtype, np.floating)):  # (integers: int64 < 1e19 fit)
        return
    big = np.finfo(dtype).max
    if np.finfo(a.dtype).max <= big:  # a cast to the same or a wider float: nothing to scan
        return
    with np.errstate(invalid="ignore", over="ignore"):
        bad = np.isfinite(a) & (np.abs(a.astype(np.float64, copy=False)) > big)
    if bad.any():
        raise ValueError(
            f"{name}={_first_bad(a, bad)} is outside the range of {np.dtype(dtype).name} "
            f"(|x| <= {big:.8g}), the precision in use; enable float64 "
            "(JAX_ENABLE_X64=1) for larger values.")


def _target_float(a):
    """The float dtype JAX gives the NumPy array ``a`` (its own if floating, else the
    default float), canonicalised to the precision in use."""
    if np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.complexfloating):
        dt = jax.dtypes.canonicalize_dtype(a.dtype)
        return np.finfo(dt).dtype
    return jax.dtypes.canonicalize_dtype(jnp.result_type(float))


def as_float_array(name: str, x, *, ndim: int | tuple[int, ...] | None = None):
    """Convert ``x`` to a floating jax array (default float dtype); check dimensionality."""
    if not _is_traced(x) and not isinstance(x, jax.Array):
        _check_fits(name, (a := host_numeric(name, x)), _target_float(a))
    arr = jnp.asarray(x)
    if not jnp.issubdtype(arr.dtype, jnp.floating):
        arr = arr.astype(jnp.result_type(float))
    return _check_ndim(name, arr, ndim)


def as_float_host(name: str, x, *, ndim: int | tuple[int, ...] | None = None,
                  weak_dtype=None):
    """As :func:`as_float_array`, but a concrete value stays a NumPy array (of the dtype JAX
    would give it) instead of becoming a device array by an eager conversion (~65-90 us each:
    seven of them were ~0.5 ms of a one-layer plane-parallel solve); for inputs that go
    straight into a jitted function, which takes NumPy arrays as they are. A traced value is
    returned by :func:`as_float_array`. NumPy has no weak types: a Python scalar, which JAX
    would make a weakly typed array that takes the dtype of what it meets, gets
    ``weak_dtype`` (e.g. the float32 of a float32 column; default: JAX's default float)."""
    if _is_traced(x) or isinstance(x, jax.Array):
        return as_float_array(name, x, ndim=ndim)
    a = host_numeric(name, x)
    _check_fits(name, a, weak_dtype if (weak_dtype is not None and isinstance(x, (int, float))
                                        and not isinstance(x, (bool, np.generic)))
                else _target_float(a))
    if (isinstance(x, (int, float)) and not isinstance(x, (bool, np.generic))
            and weak_dtype is not None):
        a = np.asarray(x, weak_dtype)
    elif np.issubdtype(a.dtype, np.floating):
        a = np.asarray(a, jax.dtypes.canonicalize_dtype(a.dtype))
    elif np.issubdtype(a.dtype, np.complexfloating):
        return as_float_array(name, x, ndim=ndim)  # as before (JAX drops the imaginary part)
    else:  # integer and bool: JAX's default float, as as_float_array
        a = np.asarray(a, jax.dtypes.canonicalize_dtype(jnp.result_type(float)))
    return _check_ndim(name, a, ndim)


def _check(name: str, x, bad, allowed: str):
    if _is_traced(x) or _is_traced(bad):
        return eqx.error_if(x, bad, f"{name} is outside the allowed range: {allowed}.")
    b = np.asarray(bad)
    if b.any():
        raise ValueError(f"{name}={_first_bad(x, b)} is not allowed: {allowed}.")
    return x


def _v(x):
    """The values to test: ``x`` itself inside a trace, else a NumPy view of it (each eager
    jnp comparison is an XLA dispatch, ~50-80 us: the checks of one plane-parallel solve
    took 1.5 ms of its 3.1 ms)."""
    return x if _is_traced(x) else np.asarray(x)


def _finite(name, x, v):
    bad = ~jnp.isfinite(v) if _is_traced(v) else ~np.isfinite(v)
    return _check(name, x, bad, "values must be finite (no NaN or inf)")


def check_finite(name: str, x):
    return _finite(name, x, _v(x))


def _in_range(name, x, bad_of, allowed):
    """Finite, then ``bad_of(values)`` false everywhere; one view of ``x`` for both."""
    v = _v(x)
    x = _finite(name, x, v)
    return _check(name, x, bad_of(v), allowed)


def check_nonnegative(name: str, x):
    return _in_range(name, x, lambda v: v < 0, "must be >= 0")


def check_positive(name: str, x):
    return _in_range(name, x, lambda v: v <= 0, "must be > 0")


def check_open_range(name: str, x, lo: float, hi: float):
    return _in_range(name, x, lambda v: (v <= lo) | (v >= hi),
                     f"must lie in the open interval ({lo}, {hi})")


def check_closed_range(name: str, x, lo: float, hi: float):
    return _in_range(name, x, lambda v: (v < lo) | (v > hi),
                     f"must lie in the closed interval [{lo}, {hi}]")


def check_half_open_range(name: str, x, lo: float, hi: float):
    return _in_range(name, x, lambda v: (v < lo) | (v >= hi), f"must lie in [{lo}, {hi})")


def check_bounds(name: str, bounds):
    """Axis-aligned box ``[[xlo, ylo, zlo], [xhi, yhi, zhi]]`` with lo < hi on every axis."""
    b = as_float_array(name, bounds)
    if b.shape != (2, 3):
        raise ValueError(f"{name} must have shape (2, 3) as [[xlo, ylo, zlo], [xhi, yhi, zhi]], "
                         f"got shape {tuple(b.shape)}.")
    b = check_finite(name, b)
    if not _is_traced(b):
        lo, hi = np.asarray(b[0]), np.asarray(b[1])
        if np.any(lo >= hi):
            axis = "xyz"[int(np.argmax(lo >= hi))]
            raise ValueError(
                f"{name} is inverted or empty along {axis}: lo={_show(lo)}, hi={_show(hi)}; "
                f"allowed: lo < hi on every axis."
            )
    return b


def check_wavelengths(name: str, wavelength_nm):
    w = as_float_array(name, wavelength_nm, ndim=(0, 1))
    return check_positive(name, w)


def as_vec3(name: str, v):
    """A finite 3-vector (position, direction, Euler angles)."""
    a = check_finite(name, as_float_array(name, v, ndim=1))
    if a.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got shape {tuple(a.shape)}.")
    return a
