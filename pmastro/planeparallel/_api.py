"""Public entry points of the plane-parallel solver: Layers, solve, Solution.

Conventions (those of DISORT, see tests/data/disort/PROVENANCE.md):

- Layers are listed top first; optical depth increases downward.
- ``fbeam`` is the beam flux through a surface normal to the beam (flux on the ground plane at
  TOA: ``mu0 * fbeam``); intensities come in units of fbeam per steradian, and the TOA
  reflectance is ``pi I / (mu0 fbeam)``. ``fisot`` / ``fluor`` are radiances of isotropic
  illumination at the top / from the surface.
- View cosines ``view_mu`` are positive: outputs are upwelling at the top and downwelling (in the
  direction whose downward cosine is mu) at the bottom. ``dphi = 0`` is the forward-scattering
  half plane for upwelling light and looks toward the sun for downwelling sky light:
  ``cos Theta = -mu mu0 + sqrt(1-mu^2) sqrt(1-mu0^2) cos(dphi)`` (upwelling).
- Phase-function moments chi_l with ``p = (1/4pi) sum (2l+1) chi_l P_l`` (chi_l = DISORT pmom_l).

Surface coupling. By default (``surface="superposition"``) every column is solved once with a
black surface for three unit sources (beam, isotropic radiance at the top, isotropic radiance
leaving the surface) and the Lambertian surface is added exactly by the adding formula
``L_surface = (fluor + A E0 / pi) / (1 - A S)``. That yields all atmospheric-correction terms at no
extra cost and makes the albedo derivative trivial. ``surface="direct"`` puts the albedo into the
boundary condition instead (DISORT's way); the two agree to rounding (tested).
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import (
    as_float_array,
    as_float_host,
    check_closed_range,
    check_finite,
    check_nonnegative,
)
from ..phase import AbstractPhaseFunction, Isotropic, Rayleigh
from ._math import legendre, safe_sqrt
from ._solver import solve_column

IMS_MOMENTS = 257  # moments chi_0..chi_256 for the exact phase series of non-polynomial phases

__all__ = ["Layers", "Solution", "solve", "solve_converged"]


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


# Evaluate layers whose phase functions share one structure as one batch (Layers._per_layer);
# False: one evaluation per layer (for before/after timings, benchmarks/scripts/pp_variants.py)
STACK_PHASES = True


def _stacked(phases):
    """The phase functions as one pytree whose leaves have a leading layer axis, or None where
    their structures or leaf shapes differ."""
    flat = [jax.tree_util.tree_flatten(p) for p in phases]
    tdef = flat[0][1]
    if any(td != tdef for _, td in flat):
        return None
    cols = list(zip(*(leaves for leaves, _ in flat), strict=True))
    if any(len({(jnp.shape(x), jnp.result_type(x)) for x in col}) > 1 for col in cols):
        return None
    return jax.tree_util.tree_unflatten(tdef, [jnp.stack(col) for col in cols])


def _leaf_phases(p):
    from ..phase import Mixture

    if isinstance(p, Mixture):
        return tuple(q for c in p.components for q in _leaf_phases(c))
    return (p,)


class Layers(eqx.Module):
    """A layered plane-parallel atmosphere, top layer first.

    - ``tau`` (L,): layer optical depths (>= 0).
    - ``ssa`` (L,): single-scattering albedos in [0, 1].
    - ``phase``: one :class:`~pmastro.phase.AbstractPhaseFunction` per layer (a tuple of length
      L), or a single one for all layers; or ``None`` when ``pmom`` is given.
    - ``pmom`` (L, K): Legendre moments chi_0..chi_{K-1} (chi_0 = 1), used when ``phase`` is
      None; the exact phase function for the single-scattering correction is then their series
      (as in DISORT). K must be at least nstr + 1 (delta-M uses chi_nstr).

    All fields are pytree leaves (vmappable, differentiable).
    """

    tau: jax.Array
    ssa: jax.Array
    phase: tuple[AbstractPhaseFunction, ...] | None
    pmom: jax.Array | None

    def __init__(self, tau, ssa, phase=None, pmom=None):
        tau = as_float_array("Layers.tau", tau, ndim=1)
        ssa = as_float_array("Layers.ssa", ssa, ndim=1)
        if tau.shape[0] == 0:
            raise ValueError("Layers.tau is empty; allowed: at least one layer.")
        if ssa.shape != tau.shape:
            raise ValueError(f"Layers.ssa has shape {tuple(ssa.shape)} but Layers.tau has "
                             f"{tuple(tau.shape)}; allowed: one value per layer.")
        self.tau = check_nonnegative("Layers.tau", tau)
        self.ssa = check_closed_range("Layers.ssa", ssa, 0.0, 1.0)
        if (phase is None) == (pmom is None):
            raise TypeError("Layers: give exactly one of phase= (phase functions) and pmom= "
                            "(Legendre moments).")
        n = tau.shape[0]
        if phase is not None:
            if isinstance(phase, AbstractPhaseFunction):
                phase = (phase,) * n
            phase = tuple(phase)
            if len(phase) != n:
                raise ValueError(f"Layers.phase has {len(phase)} entries for {n} layers; "
                                 f"allowed: one phase function per layer (or one for all).")
            for i, p in enumerate(phase):
                if not isinstance(p, AbstractPhaseFunction):
                    raise TypeError(f"Layers.phase[{i}] is a {type(p).__name__}; allowed: an "
                                    f"AbstractPhaseFunction.")
            self.phase = phase
            self.pmom = None
        else:
            pm = as_float_array("Layers.pmom", pmom, ndim=2)
            if pm.shape[0] != n:
                raise ValueError(f"Layers.pmom has shape {tuple(pm.shape)}; allowed: (L, K) with "
                                 f"L = {n} layers.")
            self.pmom = check_finite("Layers.pmom", pm)
            self.phase = None

    @property
    def n_layers(self) -> int:
        return self.tau.shape[0]

    def _per_layer(self, f):
        """``f(phase)`` for every layer's phase function, stacked: (L,) + the shape of one.

        One phase object for all layers is evaluated once. Layers whose phase functions share
        one structure (the same kinds and components, leaves of equal shape: every
        :class:`~pmastro.planeparallel.Atmosphere` column) are evaluated as one batch, ``vmap``
        over their stacked leaves, instead of once per layer: on a 40-layer column ~40x fewer
        small operations, in the forward pass and in its reverse mode."""
        phases = self.phase
        if all(p is phases[0] for p in phases):
            one = f(phases[0])
            return jnp.broadcast_to(one[None], (len(phases),) + one.shape)
        stacked = _stacked(phases) if STACK_PHASES else None
        if stacked is None:
            return jnp.stack([f(p) for p in phases])
        return jax.vmap(f)(stacked)

    def moments(self, n: int):
        """Moments chi_0..chi_{n-1} per layer, shape (L, n)."""
        if self.phase is not None:
            return self._per_layer(lambda p: p.legendre(n))
        return self.pmom[:, :n]

    def default_n_moments(self, nstr: int) -> int:
        if self.phase is not None:
            leaves = [q for p in self.phase for q in _leaf_phases(p)]
            if all(isinstance(q, (Isotropic, Rayleigh)) for q in leaves):
                return nstr + 1
            return max(nstr + 1, IMS_MOMENTS)
        return self.pmom.shape[1]

    def default_n_modes(self, nstr: int) -> int:
        """Azimuthal modes that can be non-zero: 1 for isotropic, 3 for Rayleigh, else nstr."""
        if self.phase is not None:
            leaves = [q for p in self.phase for q in _leaf_phases(p)]
            if all(isinstance(q, Isotropic) for q in leaves):
                return 1
            if all(isinstance(q, (Isotropic, Rayleigh)) for q in leaves):
                return min(3, nstr)
            return nstr
        if _is_traced(self.pmom):
            return nstr
        nz = np.nonzero(np.any(np.asarray(self.pmom[:, 1:]) != 0.0, axis=0))[0]
        lmax = int(nz[-1]) + 1 if nz.size else 0
        return nstr if lmax >= nstr else max(1, min(nstr, lmax + 1))

    def phase_values(self, cos_theta, n_moments: int):
        """Exact phase function, DISORT normalisation (4 pi p), per layer: (L,) + cos.shape."""
        if self.phase is not None:
            return 4.0 * jnp.pi * self._per_layer(lambda p: p.eval(cos_theta))
        pm = self.pmom
        pl = legendre(cos_theta, pm.shape[1])
        ls = 2.0 * jnp.arange(pm.shape[1]) + 1.0
        return jnp.tensordot(pm * ls[None, :], pl, axes=1)


class Solution(eqx.Module):
    """Outputs of :func:`solve`. Arrays over the view grid are indexed ``[dphi, mu]``.

    Intensities are in units of ``fbeam`` per sr; fluxes in units of ``fbeam``.
    Atmospheric-correction terms (``surface="superposition"`` only; else None), for a black
    surface and unit beam: ``path_reflectance`` [dphi, mu], ``T_mu0_total`` / ``T_mu0_direct``
    (downward flux transmittance for the beam), ``T_up`` [mu] (TOA radiance per unit isotropic
    radiance leaving the surface, direct + diffuse: by reciprocity the flux transmittance of a
    beam at mu), ``S_bottom`` (spherical albedo seen from below, the S of
    ``rho_toa = rho_path + T_down T_up A / (1 - S A)``) and ``S_top`` (seen from above).
    """

    toa_up_I: jax.Array
    toa_up_reflectance: jax.Array
    boa_down_diffuse_I: jax.Array
    toa_direct_down: jax.Array
    toa_diffuse_down: jax.Array
    toa_up: jax.Array
    boa_direct_down: jax.Array
    boa_diffuse_down: jax.Array
    boa_up: jax.Array
    toa_up_I_single_scatter: jax.Array
    boa_down_I_single_scatter: jax.Array
    path_reflectance: jax.Array | None = None
    T_mu0_total: jax.Array | None = None
    T_mu0_direct: jax.Array | None = None
    T_up: jax.Array | None = None
    S_bottom: jax.Array | None = None
    S_top: jax.Array | None = None


def _check_static(nstr, n_modes, n_moments):
    if isinstance(nstr, bool) or not isinstance(nstr, (int, np.integer)):
        raise TypeError(f"nstr={nstr!r} must be an int.")
    if nstr < 4 or nstr % 2:
        raise ValueError(f"nstr={nstr} is not allowed: must be an even integer >= 4.")
    if n_modes is not None and not (1 <= n_modes <= nstr):
        raise ValueError(f"n_modes={n_modes} is not allowed: must lie in [1, nstr={nstr}].")
    if n_moments < nstr + 1:
        raise ValueError(f"too few phase moments: {n_moments} (chi_0..chi_{n_moments - 1}) for "
                         f"nstr={nstr}; allowed: at least nstr + 1 = {nstr + 1} (delta-M uses "
                         f"chi_nstr).")


def _shortest(a):
    """``[0.6, 0.2]`` for an array as given, in its own dtype's shortest repr (a float32 array's
    ``tolist()`` would show 0.6000000238418579)."""
    return "[" + ", ".join(np.format_float_positional(v, unique=True, trim="0") for v in a) + "]"


def _check_view_mu(view_mu, weak_dtype=None):
    mu = as_float_host("view_mu", view_mu, ndim=1, weak_dtype=weak_dtype)
    if mu.shape[0] == 0:
        raise ValueError("view_mu is empty; allowed: at least one cosine in (0, 1].")
    mu = check_finite("view_mu", mu)
    if _is_traced(mu):
        bad = (mu <= 0) | (mu > 1)
        mu = eqx.error_if(mu, bad, "view_mu must lie in (0, 1].")
        if mu.shape[0] > 1:
            mu = eqx.error_if(mu, jnp.any(jnp.diff(mu) <= 0),
                              "view_mu must be strictly increasing.")
        return mu
    a = np.asarray(mu)
    if np.any((a <= 0) | (a > 1)):
        raise ValueError(f"view_mu={_shortest(a)} is not allowed: every view cosine must lie in "
                         f"(0, 1] (outputs are upwelling at the top and downwelling at the "
                         f"bottom for each).")
    if np.any(np.diff(a) <= 0):
        raise ValueError(f"view_mu={_shortest(a)} is not allowed: view cosines must be sorted, "
                         f"strictly increasing.")
    return mu


def _check_mu0(mu0, weak_dtype=None):
    m = as_float_host("mu0", mu0, ndim=0, weak_dtype=weak_dtype)
    m = check_finite("mu0", m)
    if _is_traced(m):
        return eqx.error_if(m, (m <= 0) | (m > 1), "mu0 must lie in (0, 1].")
    if not (0.0 < float(m) <= 1.0):
        raise ValueError(f"mu0={float(m)!r} is not allowed: must lie in (0, 1].")
    return m


def solve(layers: Layers, *, mu0, view_mu, view_dphi_deg, albedo=0.0, fbeam=1.0, fisot=0.0,
          fluor=0.0, nstr: int = 32, n_modes: int | None = None, n_moments: int | None = None,
          surface: str = "superposition", corrections: bool = True) -> Solution:
    """Solve the plane-parallel problem for one column (vmap over columns, wavelengths, ...).

    ``mu0`` in (0, 1]; ``view_mu`` sorted, in (0, 1]; ``view_dphi_deg`` relative azimuths
    [deg]; ``albedo`` Lambertian surface in [0, 1]. ``nstr`` even >= 4: streams (nstr/2 Gauss
    nodes per hemisphere). ``n_modes`` azimuthal Fourier modes (default: all that can be
    non-zero). ``n_moments``: Legendre moments used for the phase series (default nstr + 1 for
    Rayleigh/isotropic, 257 for other phase functions). ``corrections``: Nakajima-Tanaka TMS
    and IMS intensity corrections (on by default; they leave fluxes unchanged).

    Limit: delta-M truncates a forward peak (f = chi_nstr, as DISORT). For strongly
    backward-peaked phase functions (Henyey-Greenstein g <= -0.95) radiances converge slowly
    with nstr and can come out negative (g = -0.99: at every count up to 128 tried); fluxes
    are unaffected.
    :func:`solve_converged` reports such cases as not converged
    (benchmarks/RESULTS_planeparallel.md).

    Batches: for several solar cosines of one atmosphere, ``jax.vmap(..., in_axes=(None, 0))``
    over mu0 with the layers shared, so that the eigenproblems and the elimination are computed
    once and only matrix products are batched. Over wavelengths at 40 layers on CPU,
    ``jax.lax.map`` over the wavelengths of that vmap ran 1.3-1.8x faster than a second vmap at
    nstr 16-32 (its working set stays in cache), a vmap 1.3x faster at nstr 8 on two cores
    (benchmarks/RESULTS_planeparallel.md, 2026-12-18).

    Differentiable w.r.t. every array input (tau, ssa, phase parameters, albedo, mu0, view_mu,
    fluxes). At mu0 = 1 exactly, the derivative w.r.t. mu0 of azimuth-dependent radiances is
    infinite physically; it is returned as the one-sided finite part (sqrt(1 - mu0^2) has a
    zero-gradient guard).
    """
    arrays, statics = _checked_inputs(layers, (nstr,), n_modes, n_moments, surface, mu0=mu0,
                                      view_mu=view_mu, view_dphi_deg=view_dphi_deg,
                                      albedo=albedo, fbeam=fbeam, fisot=fisot, fluor=fluor)
    return _solve_impl(layers, *arrays, **statics[0], surface=surface, corrections=corrections)


def solve_ladder(layers: Layers, *, nstrs: Sequence[int], n_moments: int | None = None,
                 surface: str = "superposition", corrections: bool = True,
                 **arrays) -> tuple[Solution, ...]:
    """:func:`solve` at each stream count of ``nstrs`` (all azimuthal modes), in one compiled
    call: the inputs are checked and the call dispatched once, not once per count. For
    convergence checks in stream count, where a one-layer solve costs less than the Python
    around it (``pmastro.auto.choose_planeparallel``). ``arrays``: the array inputs of
    :func:`solve` (mu0, view_mu, view_dphi_deg, albedo, fbeam, fisot, fluor)."""
    nstrs = tuple(nstrs)
    if not nstrs:
        raise ValueError("nstrs is empty; allowed: one or more even stream counts >= 4.")
    args, statics = _checked_inputs(layers, nstrs, None, n_moments, surface, **arrays)
    return _solve_many(layers, *args, statics=tuple(statics), surface=surface,
                       corrections=corrections)


def _checked_inputs(layers, nstrs, n_modes, n_moments, surface, *, mu0, view_mu,
                    view_dphi_deg, albedo=0.0, fbeam=1.0, fisot=0.0, fluor=0.0):
    """The checks of :func:`solve`: (checked arrays, one dict of static settings per nstr)."""
    if not isinstance(layers, Layers):
        raise TypeError(f"layers is a {type(layers).__name__}; allowed: Layers.")
    if surface not in ("superposition", "direct"):
        raise ValueError(f"surface={surface!r} is not allowed: 'superposition' or 'direct'.")
    statics = []
    for nstr in nstrs:
        nm = n_moments
        if nm is None:
            nm = layers.default_n_moments(nstr) if isinstance(nstr, int) else 0
        if layers.pmom is not None:
            nm = min(nm, layers.pmom.shape[1])
        _check_static(nstr, n_modes, nm)
        statics.append(dict(nstr=nstr, n_moments=nm, n_modes=layers.default_n_modes(nstr)
                            if n_modes is None else n_modes))
    # concrete inputs stay NumPy arrays (the jitted solve takes them as they are); a Python
    # scalar gets the column's dtype, as the weakly typed array JAX made of it did
    wd = layers.tau.dtype

    def host(name, x, ndim):
        return as_float_host(name, x, ndim=ndim, weak_dtype=wd)

    mu0 = _check_mu0(mu0, wd)
    mu = _check_view_mu(view_mu, wd)
    dphi = check_finite("view_dphi_deg", host("view_dphi_deg", view_dphi_deg, 1))
    alb = check_closed_range("albedo", host("albedo", albedo, 0), 0.0, 1.0)
    fbeam = check_nonnegative("fbeam", host("fbeam", fbeam, 0))
    fisot = check_nonnegative("fisot", host("fisot", fisot, 0))
    fluor = check_nonnegative("fluor", host("fluor", fluor, 0))
    return (mu0, mu, dphi, alb, fbeam, fisot, fluor), statics


@eqx.filter_jit
def _solve_many(layers, *arrays, statics, surface, corrections):
    return tuple(_solve_impl(layers, *arrays, **st, surface=surface,
                             corrections=corrections) for st in statics)


@eqx.filter_jit
def _solve_impl(layers, mu0, mu, dphi, alb, fbeam, fisot, fluor, *, nstr, n_modes, n_moments,
                surface, corrections):
    dt = jnp.result_type(layers.tau, mu0, mu, float)
    tau = layers.tau.astype(dt)
    ssa = layers.ssa.astype(dt)
    pmom = layers.moments(n_moments).astype(dt)
    mu0 = mu0.astype(dt)
    mu = mu.astype(dt)
    dphi_rad = jnp.deg2rad(dphi.astype(dt))

    s0 = safe_sqrt(1.0 - mu0 * mu0)
    sm = safe_sqrt(1.0 - mu * mu)[None, :]
    cphi = jnp.cos(dphi_rad)[:, None]
    cos_up = jnp.clip(-mu[None, :] * mu0 + sm * s0 * cphi, -1.0, 1.0)
    cos_dn = jnp.clip(mu[None, :] * mu0 + sm * s0 * cphi, -1.0, 1.0)
    phase_up = layers.phase_values(cos_up, n_moments).astype(dt)
    phase_dn = layers.phase_values(cos_dn, n_moments).astype(dt)

    albedo_bc = alb if surface == "direct" else jnp.zeros((), dt)
    out = solve_column(tau, ssa, pmom, phase_up, phase_dn, mu0, mu, dphi_rad, albedo_bc,
                       nstr=nstr, n_modes=n_modes, corrections=corrections)
    toa, boa = out["toa_up_I"], out["boa_down_I"]  # (3, nphi, nmu): beam, fisot, fluor
    f_up, f_dn = out["toa_up_flux"], out["boa_down_diffuse_flux"]  # (3,)
    direct = out["boa_direct_flux"]
    e_total = jnp.stack([direct + f_dn[0], f_dn[1], f_dn[2]])  # total down flux at BOA
    if surface == "superposition":
        s_bot = f_dn[2] / jnp.pi
        e0 = fbeam * e_total[0] + fisot * e_total[1]
        lsurf = (fluor + alb * e0 / jnp.pi) / (1.0 - alb * s_bot)
        weights = jnp.stack([fbeam, fisot, lsurf])
        boa_up = jnp.pi * lsurf
    else:
        weights = jnp.stack([fbeam, fisot, fluor])
        boa_up = alb * (weights @ e_total) + jnp.pi * fluor
    toa_i = jnp.tensordot(weights, toa, axes=1)
    boa_i = jnp.tensordot(weights, boa, axes=1)
    sol = dict(
        toa_up_I=toa_i,
        toa_up_reflectance=jnp.pi * toa_i / (mu0 * jnp.where(fbeam > 0, fbeam, 1.0)),
        boa_down_diffuse_I=boa_i,
        toa_direct_down=fbeam * mu0,
        toa_diffuse_down=jnp.pi * fisot,
        toa_up=weights @ f_up,
        boa_direct_down=fbeam * direct,
        boa_diffuse_down=weights @ f_dn,
        boa_up=boa_up,
        toa_up_I_single_scatter=fbeam * out["toa_up_I_single_scatter"],
        boa_down_I_single_scatter=fbeam * out["boa_down_I_single_scatter"],
    )
    if surface == "superposition":
        sol.update(
            path_reflectance=jnp.pi * toa[0] / mu0,
            T_mu0_total=e_total[0] / mu0,
            T_mu0_direct=direct / mu0,
            T_up=toa[2, 0],
            S_bottom=f_dn[2] / jnp.pi,
            S_top=f_up[1] / jnp.pi,
        )
    return Solution(**sol)


CONVERGENCE_FLOOR = 1e-3  # values below this (in units of the source) are compared absolutely


def _max_change(a: Solution, b: Solution, scale: float) -> float:
    """Largest change between two solutions over the outputs users compare (TOA reflectance, BOA
    diffuse radiance, fluxes, atmospheric-correction terms): relative where a value is at least
    ``CONVERGENCE_FLOOR`` (radiances and fluxes in units of ``scale``, the source strength),
    else absolute in those units divided by the floor (so both read as a relative change)."""
    out = 0.0
    for name, s in (("toa_up_reflectance", 1.0), ("boa_down_diffuse_I", scale),
                    ("toa_up", scale), ("boa_diffuse_down", scale), ("boa_up", scale),
                    ("path_reflectance", 1.0), ("T_mu0_total", 1.0), ("T_up", 1.0),
                    ("S_bottom", 1.0), ("S_top", 1.0)):
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            continue
        x, y = np.asarray(x, float) / s, np.asarray(y, float) / s
        d = np.abs(x - y) / np.maximum(np.abs(y), CONVERGENCE_FLOOR)
        out = max(out, float(np.max(d)) if d.size else 0.0)
    return out


def solve_converged(layers: Layers, *, rtol: float = 1e-4, nstr_start: int = 32,
                    nstr_max: int = 128, **kwargs) -> tuple[Solution, dict]:
    """:func:`solve` with the stream count doubled from ``nstr_start`` until the outputs change
    by at most ``rtol`` (relative; absolute, in units of the source, below 1e-3 of it) from the
    previous count, or ``nstr_max`` is reached. Returns the solution at the last stream count
    and ``{"nstr_tried": [...], "max_change": c, "rtol": rtol, "converged": bool}``.

    Why: delta-M truncation leaves an error that falls slowly with nstr for strongly forward
    phase functions (Henyey-Greenstein g = 0.95, ssa 0.9, tau 1, sun at the zenith: TOA
    reflectance 80 % off at nstr 32, 18 % at 64, 0.4 % at 128, against nstr 256), while the
    Rayleigh and g <= 0.75 reference cases change by at most ~2e-5 from 32 to 64 streams
    (benchmarks/scripts/pp_forward.py). The change from
    n to 2n over-estimates the error at n, so the returned (2n) solution is better than the
    test says. Eager (the loop looks at values): not for ``jit`` / ``vmap``; for a batch, pick
    nstr on a representative column with this and pass it to :func:`solve`.
    """
    for name, v, lo in (("nstr_start", nstr_start, 4), ("nstr_max", nstr_max, 4)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or v % 2:
            raise ValueError(f"{name}={v!r} is not allowed: must be an even integer >= {lo}.")
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float)) or not 0.0 < rtol < 1.0:
        raise ValueError(f"rtol={rtol!r} is not allowed: a relative change in (0, 1).")
    if "nstr" in kwargs:
        raise TypeError("solve_converged chooses nstr itself: pass nstr_start / nstr_max.")
    if layers.pmom is not None:  # given moments bound the streams (delta-M needs chi_nstr)
        k = int(layers.pmom.shape[1]) - 1
        nstr_max = min(nstr_max, k - k % 2)
    nstr = min(nstr_start, nstr_max)
    fbeam = float(np.asarray(kwargs.get("fbeam", 1.0)))
    scale = fbeam if fbeam > 0 else max(float(np.asarray(kwargs.get("fisot", 0.0))),
                                        float(np.asarray(kwargs.get("fluor", 0.0))), 1e-300)
    tried, prev, change = [], None, float("inf")
    while True:
        sol = solve(layers, nstr=nstr, **kwargs)
        tried.append(nstr)
        if prev is not None:
            change = _max_change(sol, prev, scale)
            if change <= rtol:
                break
        if 2 * nstr > nstr_max:
            break
        prev, nstr = sol, 2 * nstr
    info = {"nstr_tried": tried, "max_change": change, "rtol": float(rtol),
            "converged": bool(change <= rtol)}
    return sol, info


def layers_from_components(layer_specs: Sequence[dict]) -> Layers:
    """Build :class:`Layers` from the case schema (``dtau``, ``ssa``, ``components`` with kind
    rayleigh / hg / isotropic / legendre, weight ``w`` and ``g`` or ``pmom``). No validation of
    the dict structure (see the CLI)."""
    from ..phase import HenyeyGreenstein, mix

    taus, ssas, phases = [], [], []
    for spec in layer_specs:
        taus.append(float(spec["dtau"]))
        ssas.append(float(spec["ssa"]))
        comps, ws = [], []
        for comp in spec["components"]:
            kind = comp["kind"]
            if kind == "rayleigh":
                comps.append(Rayleigh(float(comp.get("depolarization", 0.0))))
            elif kind == "hg":
                comps.append(HenyeyGreenstein(float(comp["g"])))
            elif kind == "isotropic":
                comps.append(Isotropic())
            else:
                raise ValueError(f"component kind {kind!r} is not allowed: rayleigh, hg or "
                                 f"isotropic.")
            ws.append(float(comp["w"]))
        phases.append(mix(comps, jnp.asarray(ws)))
    return Layers(jnp.asarray(taus), jnp.asarray(ssas), phase=tuple(phases))
