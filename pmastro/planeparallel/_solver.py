"""Discrete-ordinates core: one plane-parallel column, all azimuthal modes, pure ``jnp``.

Method (Stamnes & Swanson 1981; Stamnes & Conklin 1984; Stamnes et al. 1988, "DISORT"):

- Double-Gauss quadrature, ``nstr / 2`` nodes per hemisphere; Fourier decomposition in azimuth,
  modes m = 0 .. n_modes-1 (``n_modes <= nstr``).
- Delta-M scaling with ``f = chi_nstr`` (Wiscombe 1977): ``tau' = (1 - w f) tau``,
  ``w' = w (1 - f) / (1 - w f)``, ``chi'_l = (chi_l - f) / (1 - f)`` for l < nstr.
- Per layer and mode, the homogeneous solution from the reduced eigenproblem of size nstr/2,
  ``(alpha + beta)(alpha - beta) S = k^2 S``. It is symmetrised: with ``T = W M^-1``,
  ``P = T^1/2 E+ T^1/2 = S S`` (S = P^1/2 from ``eigh``) and ``R = T^1/2 E- T^1/2`` the matrix
  ``S R S`` is symmetric positive definite and has the eigenvalues k^2, so ``jnp.linalg.eigh``
  gives them with a gradient. (Not Cholesky and triangular solves: see ``pmastro._linalg`` for
  the jaxlib 0.10 deadlock of concurrent batched LAPACK calls that this avoids.)
  The odd part ``(alpha - beta) S / k`` is taken as ``k (alpha + beta)^-1 S``, which
  has no cancellation as k -> 0 (conservative scattering).
- Scaled solutions (exponentials that only decay inside their layer), so thick layers neither
  overflow nor lose precision; boundary and continuity conditions form a block-tridiagonal system
  (blocks of size nstr), solved by block elimination in a ``lax.scan`` (LU with partial pivoting
  in plain JAX, ``pmastro._linalg.solve``).
- Particular solution for the beam in the eigenbasis, ``1 / (mu0^2 k^2 - 1)``. Where mu0 comes
  within a relative 1e-5 of 1/k (the beam-eigenvalue coincidence) mu0 is moved by 2e-5 in that
  layer and mode only, as DISORT moves it by hand (its fatal error); the error this makes is
  of order 1e-5 in that mode's particular solution.
- Every w' is multiplied by (1 - 1e-8) inside (DISORT dithers w = 1 by 1e-14):
  the eigenvalue k ~ sqrt(3 (1 - w')) must stay resolvable by eigh, and gradients at w = 1 need
  it larger still (AD error ~ 2e-5 relative at 1e-8, 2e-4 at 1e-9). This biases results by
  ~1e-8 times the mean number of scatterings (~1e-5 at tau = 50, ssa = 1).
- Intensities at any user cosine by integrating the source function analytically over each
  layer; Nakajima & Tanaka (1988) TMS correction (exact single scattering with the untruncated
  phase function) and, in the aureole, their IMS correction, both as in DISORT 2.0.

Everything is written for unit beam flux ``fbeam = 1``; the caller scales.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._linalg import solve, sqrt_spd
from ._math import assoc_legendre, double_gauss, exp_diff_ratio, legendre, phi1, xi_ims

SSA_GUARD = 1e-8  # w' -> w' (1 - SSA_GUARD)
MU0_COINCIDENCE = 1e-5  # |mu0 k - 1| below this: move mu0 ...
MU0_SHIFT = 2e-5  # ... by this relative amount, in that layer and mode only
IMS_TINY = 1e-4  # DISORT's thresholds for applying the IMS correction
IMS_AUREOLE_DEG = 10.0


def _mode_layer_eigen(omega, gprime, ylm_q, parity, mu_q, w_q):
    """Homogeneous solutions of one layer and one azimuthal mode.

    Returns ``a, b`` (N, N): the upward / downward components of the solution decaying downward
    (``e^{-k (tau - tau_top)}``); the one decaying upward has them swapped. ``k`` (N,).
    """
    n_l = gprime.shape[0]
    c = (2.0 * jnp.arange(n_l) + 1.0) * gprime  # (n_l,)
    d_pp = (ylm_q * c[None, :]) @ ylm_q.T
    d_pm = (ylm_q * (c * parity)[None, :]) @ ylm_q.T
    winv = jnp.diag(1.0 / w_q)
    e_plus = winv - 0.5 * omega * (d_pp - d_pm)
    e_minus = winv - 0.5 * omega * (d_pp + d_pm)
    t = jnp.sqrt(w_q / mu_q)
    p = t[:, None] * e_plus * t[None, :]
    r = t[:, None] * e_minus * t[None, :]
    # P = S S with S symmetric (S = P^1/2); C = S R S has the eigenvalues k^2 of P R
    lc, lc_inv = sqrt_spd(0.5 * (p + p.T))
    cmat = lc @ r @ lc
    ev, yv = jnp.linalg.eigh(0.5 * (cmat + cmat.T))
    k = jnp.sqrt(jnp.maximum(ev, 1e-300))
    u = 1.0 / jnp.sqrt(w_q * mu_q)
    s = u[:, None] * (lc @ yv)
    q = u[:, None] * (lc_inv @ yv)
    a = 0.5 * (s - k[None, :] * q)
    b = 0.5 * (s + k[None, :] * q)
    return a, b, k, (s, lc_inv, yv, e_plus, e_minus)


def _mode_layer_particular(omega, gprime, ylm_q, ylm_0, parity, mu_q, w_q, mu0, k, aux, m0):
    """Beam particular solution ``Z e^{-(tau - tau_top)/mu0e}`` of one layer and mode, unit
    beam intensity at the layer top. Returns ``z_plus, z_minus`` (N,), ``mu0e`` and the source
    coefficients ``x0 = c_l * Lambda_l^m(mu0) * w / (4 pi) * (2 - delta_m0)`` used for user angles.
    """
    s, lc_inv, yv, e_plus, e_minus = aux
    u = 1.0 / jnp.sqrt(w_q * mu_q)
    n_l = gprime.shape[0]
    c = (2.0 * jnp.arange(n_l) + 1.0) * gprime
    coef = omega / (4.0 * jnp.pi) * jnp.where(m0, 1.0, 2.0)
    x0 = coef * c * ylm_0  # (n_l,): D(mu, -mu0) = sum_l c_l Lambda_l(mu) par_l Lambda_l(mu0)
    x_plus = ylm_q @ (x0 * parity)
    x_minus = ylm_q @ x0
    close = jnp.min(jnp.abs(mu0 * k - 1.0)) < MU0_COINCIDENCE
    mu0e = jnp.where(close, mu0 * (1.0 + MU0_SHIFT), mu0)
    xs = x_plus + x_minus
    xd = x_plus - x_minus
    # rhs = mu0^2 (alpha + beta) M^-1 Xs - mu0 M^-1 Xd, alpha + beta = M^-1 E+ W
    rhs = mu0e**2 / mu_q * (e_plus @ (w_q / mu_q * xs)) - mu0e / mu_q * xd
    # eigenbasis of Pi: V = U S Y, V^-1 = Y^T S^-1 U^-1
    coeff = yv.T @ (lc_inv @ (rhs / u))
    zs = s @ (coeff / (mu0e**2 * k**2 - 1.0))
    zd = mu0e / mu_q * (xs - e_minus @ (w_q * zs))
    return 0.5 * (zs + zd), 0.5 * (zs - zd), mu0e, x0


def _block_tridiag_solve(lower, diag, upper, rhs):
    """Solve a block-tridiagonal system by block elimination (lax.scan, differentiable).

    lower[r] couples row r to x[r-1] (lower[0] unused), upper[r] to x[r+1] (upper[-1] unused).
    Shapes: (n, b, b) and rhs (n, b, k).
    """
    def fwd(carry, inp):
        dprev_inv_u, yprev = carry
        lo, di, up, rh = inp
        dmod = di - lo @ dprev_inv_u
        ymod = rh - lo @ yprev
        sol = solve(dmod, jnp.concatenate([up, ymod], axis=-1))
        nb = up.shape[-1]
        return (sol[:, :nb], sol[:, nb:]), (sol[:, :nb], sol[:, nb:])

    nb = diag.shape[-1]
    init = (jnp.zeros((nb, nb), diag.dtype), jnp.zeros((nb, rhs.shape[-1]), diag.dtype))
    lower = lower.at[0].set(0.0)
    upper = upper.at[-1].set(0.0)
    _, (g, y) = jax.lax.scan(fwd, init, (lower, diag, upper, rhs))

    def bwd(xnext, inp):
        gi, yi = inp
        x = yi - gi @ xnext
        return x, x

    _, xs = jax.lax.scan(bwd, jnp.zeros_like(y[0]), (g, y), reverse=True)
    return xs


def _solve_mode(m, ylm_q, ylm_0, ylm_u, parity, omega, gprime, dtau, mu0, view_mu, mu_q, w_q,
                albedo_bc):
    """One azimuthal mode, three unit sources: beam (fbeam=1), fisot=1, fluor=1 (the last two
    only in mode 0). Returns TOA-up and BOA-down intensities at the view cosines (3, nmu), and
    at the quadrature nodes (3, N) for the fluxes."""
    n_layer = dtau.shape[0]
    n = mu_q.shape[0]
    m0 = m == 0
    dt = dtau.dtype
    eig = jax.vmap(_mode_layer_eigen, in_axes=(0, 0, None, None, None, None))
    a, b, k, aux = eig(omega, gprime, ylm_q, parity, mu_q, w_q)
    part = jax.vmap(_mode_layer_particular,
                    in_axes=(0, 0, None, None, None, None, None, None, 0, 0, None))
    zp, zm, mu0e, x0 = part(omega, gprime, ylm_q, ylm_0, parity, mu_q, w_q, mu0, k, aux, m0)

    tau_cum = jnp.concatenate([jnp.zeros((1,), dt), jnp.cumsum(dtau)])
    beam_top = jnp.exp(-tau_cum[:-1] / mu0)  # (L,) beam at each layer top
    e_beam = jnp.exp(-dtau / mu0e)  # (L,) decay of the particular solution through the layer
    ek = jnp.exp(-k * dtau[:, None])  # (L, N)
    aE = a * ek[:, None, :]
    bE = b * ek[:, None, :]
    m0f = jnp.where(m0, 1.0, 0.0).astype(dt)
    refl = 2.0 * albedo_bc * m0f * (w_q * mu_q)[None, :] * jnp.ones((n, 1), dt)  # (N, N)

    # Block row r: [I- continuity at the top of layer r ; I+ continuity at the bottom of layer r]
    diag_top = jnp.concatenate([b, aE], axis=2)  # (L, N, 2N)
    diag_bot = jnp.concatenate([aE, b], axis=2)
    diag_bot = diag_bot.at[-1].set(jnp.concatenate([aE[-1] - refl @ bE[-1],
                                                     b[-1] - refl @ a[-1]], axis=1))
    diag = jnp.concatenate([diag_top, diag_bot], axis=1)  # (L, 2N, 2N)
    zero = jnp.zeros((n_layer, n, 2 * n), dt)
    low_top = -jnp.concatenate([jnp.roll(bE, 1, axis=0), jnp.roll(a, 1, axis=0)], axis=2)
    lower = jnp.concatenate([low_top, zero], axis=1)
    up_bot = -jnp.concatenate([jnp.roll(a, -1, axis=0), jnp.roll(bE, -1, axis=0)], axis=2)
    upper = jnp.concatenate([zero, up_bot], axis=1)

    # Right-hand sides for the 3 sources
    zpb = zp * beam_top[:, None]  # particular at layer top
    zmb = zm * beam_top[:, None]
    zpb_bot = zpb * e_beam[:, None]
    zmb_bot = zmb * e_beam[:, None]
    rhs_top = jnp.concatenate([jnp.zeros((1, n), dt), zmb_bot[:-1]], axis=0) - zmb  # (L, N)
    rhs_bot = jnp.concatenate([zpb[1:], jnp.zeros((1, n), dt)], axis=0) - zpb_bot
    surf_beam = albedo_bc * m0f * mu0 * jnp.exp(-tau_cum[-1] / mu0) / jnp.pi
    rhs_bot = rhs_bot.at[-1].set(surf_beam - zpb_bot[-1] + refl @ zmb_bot[-1])
    beam_rhs = jnp.concatenate([rhs_top, rhs_bot], axis=1)  # (L, 2N)
    iso_rhs = jnp.zeros((n_layer, 2 * n), dt).at[0, :n].set(m0f)
    fl_rhs = jnp.zeros((n_layer, 2 * n), dt).at[-1, n:].set(m0f)
    rhs = jnp.stack([beam_rhs, iso_rhs, fl_rhs], axis=-1)  # (L, 2N, 3)
    coef = _block_tridiag_solve(lower, diag, upper, rhs)  # (L, 2N, 3)
    cp, cm = coef[:, :n, :], coef[:, n:, :]  # (L, N, 3)
    is_beam = jnp.array([1.0, 0.0, 0.0], dt)

    # Quadrature intensities at TOA (up) and BOA (down)
    i_top_up = (a[0] @ cp[0] + bE[0] @ cm[0]) + zpb[0][:, None] * is_beam[None, :]  # (N, 3)
    i_bot_dn = (bE[-1] @ cp[-1] + a[-1] @ cm[-1]) + zmb_bot[-1][:, None] * is_beam[None, :]

    # Source-function integration at the user cosines
    n_l = gprime.shape[1]
    c = (2.0 * jnp.arange(n_l) + 1.0)[None, :] * gprime  # (L, n_l)
    wy = w_q[:, None] * ylm_q  # (N, n_l)

    def proj(gp, gm):  # (L, N, J) components at +mu_i, -mu_i -> (L, n_l, J)
        return (jnp.einsum("il,nij->nlj", wy, gp)
                + parity[None, :, None] * jnp.einsum("il,nij->nlj", wy, gm))

    half_w = 0.5 * omega[:, None, None]
    pd = proj(a, b) * c[:, :, None]  # decaying-downward solution
    pu = proj(b, a) * c[:, :, None]
    h_d_up = half_w * jnp.einsum("ul,nlj->nuj", ylm_u, pd)  # (L, nmu, N)
    h_u_up = half_w * jnp.einsum("ul,nlj->nuj", ylm_u, pu)
    h_d_dn = half_w * jnp.einsum("ul,nlj->nuj", ylm_u, pd * parity[None, :, None])
    h_u_dn = half_w * jnp.einsum("ul,nlj->nuj", ylm_u, pu * parity[None, :, None])
    pz = proj(zp[:, :, None], zm[:, :, None])[..., 0] * c  # (L, n_l)
    hz_up = 0.5 * omega[:, None] * (pz @ ylm_u.T) + (x0 * parity[None, :]) @ ylm_u.T  # (L, nmu)
    hz_dn = 0.5 * omega[:, None] * ((pz * parity[None, :]) @ ylm_u.T) + x0 @ ylm_u.T

    mu = view_mu[None, :]  # (1, nmu)
    d = dtau[:, None]  # (L, 1)
    kk = k[:, None, :]  # (L, 1, N)
    dd = d[:, :, None]
    muu = mu[:, :, None]
    # (1 - e^{-(k + 1/mu) D}) / (1 + k mu) = D/mu * phi1((k + 1/mu) D)
    same_dir = dd / muu * phi1((kk + 1.0 / muu) * dd)
    opp_dir = dd / muu * exp_diff_ratio(kk * dd, dd / muu)
    beam_int_up = mu0e[:, None] / (mu0e[:, None] + mu) * (-jnp.expm1(-d * (1.0 / mu0e[:, None]
                                                                            + 1.0 / mu)))
    beam_int_dn = d / mu * exp_diff_ratio(d / mu0e[:, None], d / mu)
    # up: C+ with decaying-downward solution integrates as same_dir; C- as opp_dir
    src_up = (jnp.einsum("nuj,nuj,njs->nus", h_d_up, same_dir, cp)
              + jnp.einsum("nuj,nuj,njs->nus", h_u_up, opp_dir, cm))
    src_up = src_up + (beam_top[:, None] * hz_up * beam_int_up)[:, :, None] * is_beam[None, None, :]
    src_dn = (jnp.einsum("nuj,nuj,njs->nus", h_d_dn, opp_dir, cp)
              + jnp.einsum("nuj,nuj,njs->nus", h_u_dn, same_dir, cm))
    src_dn = src_dn + (beam_top[:, None] * hz_dn * beam_int_dn)[:, :, None] * is_beam[None, None, :]

    flux_dn_q = 2.0 * (w_q * mu_q) @ i_bot_dn  # (3,) /pi: diffuse flux / pi
    i_surf = m0f * albedo_bc * flux_dn_q + jnp.stack([surf_beam, jnp.zeros((), dt), m0f])
    att_top = jnp.exp(-tau_cum[:-1, None] / mu)  # (L, nmu)
    att_all = jnp.exp(-tau_cum[-1] / mu)  # (1, nmu)
    att_bot = jnp.exp(-(tau_cum[-1] - tau_cum[1:, None]) / mu)
    toa_up = att_all[0][:, None] * i_surf[None, :] + jnp.einsum("nu,nus->us", att_top, src_up)
    boa_dn = jnp.einsum("nu,nus->us", att_bot, src_dn)
    boa_dn = boa_dn + att_all[0][:, None] * jnp.array([0.0, 1.0, 0.0], dt)[None, :] * m0f
    return toa_up.T, boa_dn.T, i_top_up.T, i_bot_dn.T


def _single_scatter(phase_up, phase_dn, omega, tau_cum, mu0, view_mu):
    """Single-scattered intensities (unit beam) at TOA up and BOA down, exact for piecewise
    homogeneous layers. ``phase_*``: (L, nphi, nmu), DISORT-normalised (mean over the sphere 1),
    ``omega`` (L,), ``tau_cum`` (L+1,)."""
    mu = view_mu[None, None, :]
    top = tau_cum[:-1, None, None]
    bot = tau_cum[1:, None, None]
    dtl = bot - top
    s = 1.0 / mu + 1.0 / mu0
    up = (omega[:, None, None] * phase_up * mu0 / (mu0 + mu) * jnp.exp(-top * s)
          * (-jnp.expm1(-dtl * s)))
    total = tau_cum[-1]
    dn = (omega[:, None, None] * phase_dn * jnp.exp(-(total - bot) / mu) * jnp.exp(-top / mu0)
          * dtl / mu * exp_diff_ratio(dtl / mu0, dtl / mu))
    return jnp.sum(up, axis=0) / (4.0 * jnp.pi), jnp.sum(dn, axis=0) / (4.0 * jnp.pi)


def solve_column(tau, ssa, pmom, phase_up, phase_dn, mu0, view_mu, dphi_rad, albedo_bc, *,
                 nstr: int, n_modes: int, corrections: bool = True):
    """Unit-source solution of one column (no validation; see :func:`pmastro.planeparallel.solve`).

    ``pmom`` (L, K) Legendre moments chi_0..chi_{K-1} (K >= nstr + 1); ``phase_up/dn`` the exact
    phase function (DISORT normalisation) at the TOA-up / BOA-down view directions (L, nphi, nmu).
    Returns a dict of arrays for the sources beam / fisot / fluor (leading axis 3).
    """
    dt = tau.dtype
    n_half = nstr // 2
    mu_q_np, w_q_np = double_gauss(n_half)
    mu_q = jnp.asarray(mu_q_np, dt)
    w_q = jnp.asarray(w_q_np, dt)
    # delta-M
    f = pmom[:, nstr]
    gprime = (pmom[:, :nstr] - f[:, None]) / (1.0 - f[:, None])
    wf = ssa * f
    tau_s = (1.0 - wf) * tau
    omega_s = ssa * (1.0 - f) / (1.0 - wf)
    omega_g = omega_s * (1.0 - SSA_GUARD)

    ylm_q = assoc_legendre(mu_q, nstr, n_modes)  # (M, n_l, N)
    ylm_0 = assoc_legendre(mu0, nstr, n_modes)  # (M, n_l)
    ylm_u = assoc_legendre(view_mu, nstr, n_modes)  # (M, n_l, nmu)
    ls = np.arange(nstr)
    ms = np.arange(n_modes)
    parity = jnp.asarray((-1.0) ** (ls[None, :] + ms[:, None]), dt)  # (M, n_l)

    def one(m, yq, y0, yu, par):
        return _solve_mode(m, yq.T, y0, yu.T, par, omega_g, gprime, tau_s, mu0, view_mu, mu_q,
                           w_q, albedo_bc)

    toa_m, boa_m, q_top, q_bot = jax.vmap(one)(jnp.arange(n_modes), ylm_q, ylm_0, ylm_u, parity)
    # (M, 3, nmu) -> azimuth sum
    cosm = jnp.cos(jnp.asarray(ms, dt)[:, None] * dphi_rad[None, :])  # (M, nphi)
    toa = jnp.einsum("msu,mp->spu", toa_m, cosm)
    boa = jnp.einsum("msu,mp->spu", boa_m, cosm)
    flux_up_toa = 2.0 * jnp.pi * q_top[0] @ (w_q * mu_q)  # (3,)
    flux_dn_boa = 2.0 * jnp.pi * q_bot[0] @ (w_q * mu_q)  # (3,) diffuse (scaled)

    tau_cum = jnp.concatenate([jnp.zeros((1,), dt), jnp.cumsum(tau)])
    tau_cum_s = jnp.concatenate([jnp.zeros((1,), dt), jnp.cumsum(tau_s)])
    direct_boa = mu0 * jnp.exp(-tau_cum[-1] / mu0)
    direct_boa_s = mu0 * jnp.exp(-tau_cum_s[-1] / mu0)
    out = {
        "toa_up_I": toa,  # (3, nphi, nmu)
        "boa_down_I": boa,
        "toa_up_flux": flux_up_toa,
        "boa_down_diffuse_flux": flux_dn_boa + jnp.array([1.0, 0.0, 0.0], dt) * (
            direct_boa_s - direct_boa),
        "boa_direct_flux": direct_boa,
    }
    ss_up, ss_dn = _single_scatter(phase_up, phase_dn, ssa, tau_cum, mu0, view_mu)
    out["toa_up_I_single_scatter"] = ss_up
    out["boa_down_I_single_scatter"] = ss_dn
    if corrections:
        corr_up, corr_dn = _nt_corrections(pmom, gprime, f, ssa, omega_s, tau, tau_s, phase_up,
                                           phase_dn, mu0, view_mu, dphi_rad, nstr=nstr)
        out["toa_up_I"] = out["toa_up_I"].at[0].add(corr_up)
        out["boa_down_I"] = out["boa_down_I"].at[0].add(corr_dn)
    return out


def _nt_corrections(pmom, gprime, f, ssa, omega_s, tau, tau_s, phase_up, phase_dn, mu0, view_mu,
                    dphi_rad, *, nstr):
    """TMS (up and down) and IMS (down, aureole) corrections, as DISORT 2.0 (STWL sec. 3.6)."""
    dt = tau.dtype
    tau_cum_s = jnp.concatenate([jnp.zeros((1,), dt), jnp.cumsum(tau_s)])
    n_l = nstr
    c = (2.0 * jnp.arange(n_l) + 1.0)[None, :] * gprime  # (L, n_l)
    corr = []
    cos_up = _safe_cos(mu0, view_mu, dphi_rad, 1.0)
    cos_dn = _safe_cos(mu0, view_mu, dphi_rad, -1.0)
    for cth, ph_exact in ((cos_up, phase_up), (cos_dn, phase_dn)):
        pl = legendre(cth, n_l)  # (n_l, nphi, nmu)
        phasm = jnp.einsum("nl,lpu->npu", c, pl)
        phast = ph_exact / (1.0 - f * ssa)[:, None, None]
        corr.append((phast, phasm))
    (t_up, m_up), (t_dn, m_dn) = corr
    a_up, a_dn = _single_scatter(t_up, t_dn, ssa, tau_cum_s, mu0, view_mu)
    b_up, b_dn = _single_scatter(m_up, m_dn, omega_s, tau_cum_s, mu0, view_mu)
    corr_up = a_up - b_up
    corr_dn = a_dn - b_dn

    # IMS: secondary scattering in the aureole, at the bottom level (DISORT c_secondary_scat)
    k_all = pmom.shape[1]
    wdt = ssa * tau
    stau = jnp.sum(tau)
    wsum = jnp.sum(wdt)
    fsum = jnp.sum(wdt * f)
    ok = (wsum > IMS_TINY) & (fsum > IMS_TINY) & (stau > IMS_TINY)
    wsum_s = jnp.where(ok, wsum, 1.0)
    fbar = fsum / wsum_s
    wbar = wsum / jnp.where(ok, stau, 1.0)
    fw = fbar * wbar
    pl = legendre(cos_dn, k_all)  # (K, nphi, nmu)
    kk = jnp.arange(k_all, dtype=dt)
    gsum = jnp.sum(pmom * wdt[:, None], axis=0)  # (K,)
    gbar = jnp.where(ok, gsum / jnp.where(ok, fw * stau, 1.0), 0.0)
    gfac = jnp.where(kk < nstr, 1.0, gbar * (2.0 - gbar))
    pspike = jnp.einsum("k,kpu->pu", gfac * (2.0 * kk + 1.0), pl)
    umu0p = mu0 / (1.0 - fw)
    xi = xi_ims(view_mu, umu0p, stau)[None, :]
    duims = fw * fw / (1.0 - fw) * pspike * xi / (4.0 * jnp.pi)
    theta0 = jnp.degrees(jnp.arccos(jnp.clip(-mu0, -1.0, 1.0)))
    thetap = jnp.degrees(jnp.arccos(-view_mu))
    aureole = (jnp.abs(theta0 - thetap) <= IMS_AUREOLE_DEG)[None, :]
    corr_dn = corr_dn - jnp.where(aureole & ok, duims, 0.0)
    return corr_up, corr_dn


def _safe_cos(mu0, view_mu, dphi_rad, sign):
    """cos(Theta) of the scattering from the beam (direction -mu0, dphi = 0) into
    (sign * mu, dphi): ``-sign mu mu0 + sqrt(1-mu^2) sqrt(1-mu0^2) cos(dphi)``."""
    from ._math import safe_sqrt

    mu = view_mu[None, :]
    c = (-sign * mu * mu0 + safe_sqrt(1.0 - mu * mu) * safe_sqrt(1.0 - mu0 * mu0)
         * jnp.cos(dphi_rad)[:, None])
    return jnp.clip(c, -1.0, 1.0)
