"""Discrete-ordinates core: one plane-parallel column, all azimuthal modes, pure ``jnp``.

Method (Stamnes & Swanson 1981; Stamnes & Conklin 1984; Stamnes et al. 1988, "DISORT"):

- Double-Gauss quadrature, ``nstr / 2`` nodes per hemisphere; Fourier decomposition in azimuth,
  modes m = 0 .. n_modes-1 (``n_modes <= nstr``).
- Delta-M scaling with ``f = chi_nstr`` (Wiscombe 1977): ``tau' = (1 - w f) tau``,
  ``w' = w (1 - f) / (1 - w f)``, ``chi'_l = (chi_l - f) / (1 - f)`` for l < nstr.
- Per layer and mode, the homogeneous solution from the reduced eigenproblem of size nstr/2,
  ``(alpha + beta)(alpha - beta) S = k^2 S``. It is symmetrised: with ``T = W M^-1``,
  ``P = T^1/2 E+ T^1/2 = L L^T`` (Cholesky, plain JAX: ``pmastro._linalg.cholesky_inv``) and
  ``R = T^1/2 E- T^1/2`` the matrix ``L^T R L`` is symmetric positive definite and has the
  eigenvalues k^2, so one ``jnp.linalg.eigh`` gives them (the only LAPACK call: see
  ``pmastro._linalg`` for the jaxlib 0.10 deadlock of concurrent batched LAPACK calls). In
  float64 their derivative comes from first-order perturbation theory of ``P R``
  (:func:`_eig_pair`), so neither the Cholesky elimination nor ``eigh`` is differentiated. The
  odd part ``(alpha - beta) S / k`` is taken as ``k (alpha + beta)^-1 S``, which has no
  cancellation as k -> 0 (conservative scattering).
- Scaled solutions (exponentials that only decay inside their layer), so thick layers neither
  overflow nor lose precision; boundary and continuity conditions form a block-tridiagonal system
  (blocks of size nstr) in the unknowns ``sigma, delta = (C+ +- C-) / 2`` per layer (the two
  scaled solutions coincide as k -> 0 in thin layers, which makes C+- ill conditioned; see
  ``_solve_mode``). It is solved by block elimination in a ``lax.scan`` split into a sweep over
  the matrix only (:func:`_block_tridiag_factor`: Schur complements, explicit block inverses by
  Gauss-Jordan with partial pivoting, ``pmastro._linalg.inv``) and sweeps of matrix products per
  right-hand side (:func:`_block_tridiag_apply`).
- Nothing but the beam's right-hand side and particular solution depends on mu0, and the
  particular solution is written as mu0-independent matrices applied to ``Lambda^m(mu0)``
  (:func:`_mode_beam_ops`). Under ``jax.vmap(solve, in_axes=(None, 0, ...))`` over solar
  cosines with shared layers, the eigenproblems, the factorisation and the diffuse (fisot,
  fluor) solutions are therefore computed once, unbatched; only matrix products are batched.
- Particular solution for the beam in the eigenbasis, ``1 / (mu0^2 k^2 - 1)``. Where mu0 comes
  within a relative 1e-5 of 1/k (the beam-eigenvalue coincidence) mu0 is moved by 2e-5 in that
  layer and mode only, as DISORT moves it by hand (its fatal error); the error this makes is
  of order 1e-5 in that mode's particular solution.
- Every w' is multiplied by (1 - 1e-8) inside (DISORT dithers w = 1 by 1e-14):
  the eigenvalue k ~ sqrt(3 (1 - w')) must stay resolvable by eigh, and gradients at w = 1 need
  it larger still (AD error ~ 2e-5 relative at 1e-8, 2e-4 at 1e-9). This biases results by
  ~1e-8 times the mean number of scatterings (~1e-5 at tau = 50, ssa = 1).
  In float32, where 1 - 1e-8 rounds to 1 (k = 0: a singular system, NaN), the guard is 1e-5
  (``SSA_GUARD_F32``): float32 results are within ~1e-3 of float64 (tests/planeparallel/
  test_pp_float32.py).
- Intensities at any user cosine by integrating the source function analytically over each
  layer; Nakajima & Tanaka (1988) TMS correction (exact single scattering with the untruncated
  phase function) and, in the aureole, their IMS correction, both as in DISORT 2.0.

Everything is written for unit beam flux ``fbeam = 1``; the caller scales.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._linalg import cholesky_inv, inv
from ._math import assoc_legendre, double_gauss, legendre, xi_ims

# Azimuthal modes are solved together (vmap) or, where their working set leaves the cache, in
# chunks of MODE_CHUNK (lax.map with batch_size): from n_layers * nstr^2 >= MODE_CHUNK_FROM on.
# Measured (shared-geometry 40-layer batch, benchmarks/RESULTS_planeparallel.md, 2026-12-18):
# chunks of 4 modes 1.26x faster at nstr 32, 1.13x at nstr 64, 0.86x at nstr 16.
MODE_CHUNK = 4
MODE_CHUNK_FROM = 32768
SSA_GUARD = 1e-8  # w' -> w' (1 - SSA_GUARD)
SSA_GUARD_F32 = 1e-5  # the same in float32 (1 - 1e-8 rounds to 1 there: k = 0, singular)
MU0_COINCIDENCE = 1e-5  # |mu0 k - 1| below this: move mu0 ...
MU0_SHIFT = 2e-5  # ... by this relative amount, in that layer and mode only
IMS_TINY = 1e-4  # DISORT's thresholds for applying the IMS correction
IMS_AUREOLE_DEG = 10.0


# Products of small matrices batched over layers (and, under vmap, modes and solar cosines):
# XLA:CPU runs a batched ``dot`` with a 4-row or 4-deep matrix (nstr = 8) matrix by matrix, at
# 0.14 us each in a batch of 640, several times a fused broadcast-multiply-sum over the whole
# batch. ``_mm`` and ``_mv`` write such products (i or k at most BMM_SMALL, i k j at most
# BMM_BCAST_MAX) that way and leave the others to ``@``: at nstr 16 the broadcast form made the
# solver slower (likely: the reduction fusions then recompute their producers, and the
# gradient's transposed products reduce over a non-minor axis). Measured:
# benchmarks/RESULTS_planeparallel.md (2026-12-20).
BMM_SMALL = 4
BMM_BCAST_MAX = 512
# The same for products that are never differentiated (``nodiff``: the block elimination and its
# solves, under implicit differentiation, and the eigen-solution's primal in float64, under
# perturbation theory), where only the forward cost counts.
BMM_SMALL_ND = 8
BMM_BCAST_MAX_ND = 512


def _small(i, k, j, nodiff=False, dtype=np.float64):
    """Whether the product of an (i, k) and a (k, j) block takes the broadcast form."""
    if jnp.finfo(dtype).eps > 1e-10:
        # float32 keeps every product as ``@``: its gradient for a conservative layer is
        # rounding-limited (see _mode_eigen), and the broadcast form's other summation order
        # moved d/d ssa of the ssa = 1 layer of test_pp_float32.py from 3e-3 to 7.4e-3 of float64
        return False
    if nodiff:
        return min(i, k) <= BMM_SMALL_ND and i * k * j <= BMM_BCAST_MAX_ND
    return min(i, k) <= BMM_SMALL and i * k * j <= BMM_BCAST_MAX


def _mm(a, b, nodiff=False):
    """``a @ b`` for ``a`` (..., i, k) and ``b`` (..., k, j) (batch dimensions broadcast as for
    ``@``), as ``sum_k a[..., i, k, None] * b[..., None, k, j]`` for the small products above."""
    if not _small(a.shape[-2], a.shape[-1], b.shape[-1], nodiff, a.dtype):
        return a @ b
    a, b = _same_rank(a, b, 0)
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def _mv(a, x):
    """``a @ x`` for ``a`` (..., i, k) and vectors ``x`` (..., k) (the einsum
    ``...ik,...k->...i``), as :func:`_mm`."""
    if not _small(a.shape[-2], a.shape[-1], 1, dtype=a.dtype):
        return jnp.einsum("...ik,...k->...i", a, x)
    a, x = _same_rank(a, x, 1)
    return jnp.sum(a * x[..., None, :], axis=-1)


def _same_rank(a, b, shift):
    """Leading unit axes so that ``a.ndim - shift == b.ndim`` (batch dimensions broadcast
    explicitly: the tests run with ``jax_numpy_rank_promotion = "raise"``)."""
    d = a.ndim - shift - b.ndim
    return (a, b.reshape((1,) * d + b.shape)) if d > 0 else (a.reshape((1,) * -d + a.shape), b)


PHI1_SERIES = 1e-4  # as pmastro.planeparallel._math.phi1


@jax.custom_jvp
def phi1(x):
    """``(1 - exp(-x)) / x`` for x >= 0 (= ``_math.phi1``), with a derivative that reuses the
    primal's ``expm1``: ``phi1' = (e^{-x} - phi1) / x`` (series ``-1/2 + x/3`` near 0)."""
    small = x < PHI1_SERIES
    xs = jnp.where(small, 1.0, x)
    return jnp.where(small, 1.0 - 0.5 * x + x * x / 6.0, -jnp.expm1(-xs) / xs)


@phi1.defjvp
def _phi1_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    small = x < PHI1_SERIES
    xs = jnp.where(small, 1.0, x)
    em1 = jnp.expm1(-xs)
    val = jnp.where(small, 1.0 - 0.5 * x + x * x / 6.0, -em1 / xs)
    der = jnp.where(small, -0.5 + x / 3.0 - x * x / 8.0, (1.0 + em1 - val) / xs)
    return val, der * dx


def exp_diff_ratio(a, b):
    """``(exp(-a) - exp(-b)) / (b - a)`` for a, b >= 0 (= ``_math.exp_diff_ratio``)."""
    lo = jnp.minimum(a, b)
    return jnp.exp(-lo) * phi1(jnp.abs(b - a))


# The eigen-solution's derivative in float64: perturbation theory (_eig_pair, True) or autodiff
# through Cholesky and eigh (False; float32 always). Measured (benchmarks/RESULTS_planeparallel.md,
# 2026-12-20): the gradient of the shared-geometry 40-layer batch 1.03-1.07x faster.
EIG_JVP = True


def _cholesky_eigh(p, r, nodiff=False):
    """``P = L L^T`` (Cholesky, plain JAX) and ``L^T R L = Y diag(ev) Y^T`` (one batched
    ``eigh``) for symmetric ``p`` and ``r`` (L, N, N): returns ``ev, L, L^-1, Y``."""
    lc, lc_inv = jax.vmap(cholesky_inv)(p)
    cmat = _mm(_mm(jnp.swapaxes(lc, 1, 2), r, nodiff=nodiff), lc, nodiff=nodiff)
    ev, yv = jnp.linalg.eigh(0.5 * (cmat + jnp.swapaxes(cmat, 1, 2)))
    return ev, lc, lc_inv, yv


@jax.custom_jvp
def _eig_pair(p, r):
    """Eigenvalues ``ev`` = k^2 (L, N) of ``P R`` for symmetric ``P`` (positive definite) and
    ``R`` (L, N, N), with right eigenvectors ``Vr`` of ``P R`` and ``Vl`` of ``R P`` scaled so
    that ``Vl^T Vr = I`` and ``Vr^T R Vr = diag(ev)`` (so ``Vl = R Vr / ev``, ``P Vl = Vr``).

    Forward: ``P = L L^T`` (Cholesky, plain JAX), ``L^T R L = Y diag(ev) Y^T`` (one batched
    ``eigh``), ``Vr = L Y``, ``Vl = L^-T Y``. Derivative from first-order perturbation theory of
    the non-symmetric problem, so neither the Cholesky elimination nor ``eigh`` is
    differentiated: with ``A1 = Vl^T dP Vl``, ``A2 = Vr^T dR Vr`` and ``C = Vl^T d(P R) Vr =
    A1 diag(ev) + A2``, ``d ev = diag(C)``, ``dVr = Vr G``, ``dVl = -Vl G^T``, where ``G_ij =
    C_ij / (ev_j - ev_i)`` off the diagonal and ``G_jj = (A1)_jj / 2`` keeps the scaling
    ``Vr^T R Vr = diag(ev)`` (and ``Vl^T Vr = I``) to first order."""
    ev, lc, lc_inv, yv = _cholesky_eigh(p, r, nodiff=True)
    return ev, _mm(lc, yv, nodiff=True), _mm(jnp.swapaxes(lc_inv, 1, 2), yv, nodiff=True)


@_eig_pair.defjvp
def _eig_pair_jvp(primals, tangents):
    (p, r), (dp, dr) = primals, tangents
    ev, vr, vl = _eig_pair(p, r)
    t = lambda x: jnp.swapaxes(x, 1, 2)
    a1 = _mm(_mm(t(vl), dp), vl)
    c = a1 * ev[:, None, :] + _mm(_mm(t(vr), dr), vr)
    n = ev.shape[1]
    eye = jnp.eye(n, dtype=bool)
    gap = ev[:, None, :] - ev[:, :, None]  # ev_j - ev_i
    g = jnp.where(eye, 0.5 * a1, c / jnp.where(eye, 1.0, gap))
    return (ev, vr, vl), (jnp.diagonal(c, axis1=1, axis2=2), _mm(vr, g), -_mm(vl, t(g)))


def _mode_eigen(omega, gprime, ylm_q, parity, mu_q, w_q):
    """Homogeneous solutions of one azimuthal mode in every layer (omega (L,), gprime (L, n_l)).

    Returns ``a, b`` (L, N, N): the upward / downward components of the solution decaying
    downward (``e^{-k (tau - tau_top)}``); the one decaying upward has them swapped. ``k``
    (L, N). ``aux``: what the particular solution needs.
    The phase matrices ``D(+-mu_i, +-mu_j) = sum_l c_l Lambda_l(mu_i) (par_l) Lambda_l(mu_j)``
    of all layers come from one product with the per-mode table ``Lambda_l(mu_i) Lambda_l(mu_j)``.
    """
    n_l = gprime.shape[1]
    n = mu_q.shape[0]
    c = (2.0 * jnp.arange(n_l) + 1.0)[None, :] * gprime  # (L, n_l)
    t = jnp.sqrt(w_q / mu_q)
    yt = ylm_q * t[:, None]  # (N, n_l)
    qt = (yt.T[:, :, None] * yt.T[:, None, :]).reshape(n_l, -1)  # (n_l, N N)
    half_w = 0.5 * omega[:, None]
    # T^1/2 E+- T^1/2 with E+ = W^-1 - w/2 (D++ - D+-), E- = W^-1 - w/2 (D++ + D+-)
    m_inv = jnp.diag(1.0 / mu_q)[None]
    p = m_inv - ((half_w * c * (1.0 - parity)[None, :]) @ qt).reshape(-1, n, n)
    r = m_inv - ((half_w * c * (1.0 + parity)[None, :]) @ qt).reshape(-1, n, n)
    u = 1.0 / jnp.sqrt(w_q * mu_q)
    if EIG_JVP and jnp.finfo(p.dtype).eps < 1e-10:
        ev, vr, vl = _eig_pair(0.5 * (p + jnp.swapaxes(p, 1, 2)),
                               0.5 * (r + jnp.swapaxes(r, 1, 2)))
        vinv = jnp.swapaxes(vl, 1, 2) * (1.0 / u)[None, None, :]  # V^-1 = Vl^T U^-1
    else:
        # float32 (and EIG_JVP off): autodiff through Cholesky and eigh, and V^-1 formed as
        # Y^T (L^-1 U^-1), as before _eig_pair. In float32 the gradient for a conservative
        # layer is rounding-limited: forming V^-1 as (L^-T Y)^T U^-1 instead (the same matrix)
        # moved d/d ssa of the ssa = 1 layer of test_pp_float32.py from 3e-3 to 8.7e-3 of
        # float64, with either derivative; so float32 keeps this path, bit for bit.
        ev, lc, lc_inv, yv = _cholesky_eigh(0.5 * (p + jnp.swapaxes(p, 1, 2)), r)
        sq = _mm(jnp.concatenate([lc, jnp.swapaxes(lc_inv, 1, 2)], axis=1), yv)  # (L, 2N, N)
        vr, vl = sq[:, :n], sq[:, n:]
        vinv = _mm(jnp.swapaxes(yv, 1, 2), lc_inv * (1.0 / u)[None, None, :])
    k = jnp.sqrt(jnp.maximum(ev, 1e-300))
    s = u[None, :, None] * vr
    q = u[None, :, None] * vl
    a = 0.5 * (s - k[:, None, :] * q)
    b = 0.5 * (s + k[:, None, :] * q)
    # E- W = T^-1/2 R T^1/2 (for the particular solution)
    em = r * (1.0 / t)[None, :, None] * (w_q / t)[None, None, :]
    return a, b, k, (s, vinv, em, k[:, None, :] * q)


def _mode_beam_ops(omega, gprime, ylm_q, ylm_u, parity, mu_q, w_q, m0, aux):
    """The beam particular solution of one mode in every layer as matrices that do not depend on
    mu0 (so a batch of solar cosines reuses them and applies them as matrix products).

    The particular solution ``Z e^{-(tau - tau_top)/mu0e}`` (unit beam at the layer top) is, with
    ``x0 = c_l * Lambda_l^m(mu0) * w / (4 pi) * (2 - delta_m0)`` the source coefficients and
    ``Xs, Xd`` their sums/differences at +-mu_i:
    ``rhs = mu0e^2 M^-1 E+ W M^-1 Xs - mu0e M^-1 Xd``, ``Zs = V (V^-1 rhs / (mu0e^2 k^2 - 1))``
    (eigenbasis V = U L Y, V^-1 = Y^T L^-1 U^-1), ``Zd = mu0e M^-1 (Xs - E- W Zs)``,
    ``Z+- = (Zs +- Zd) / 2``. Everything linear in ``Lambda^m(mu0)`` is stacked in ``lin``
    (L, 3N + 2 nmu, n_l) (rows: V^-1 M^-1 E+ W M^-1 Xs | V^-1 M^-1 Xd | Xs | x0 terms of the
    source function at the view cosines, up | down), to be applied to Lambda^m(mu0); ``hz``
    (L, nmu, 2N) maps ``[Zs; Zd]`` to the source-function coefficients at the view cosines
    (up; the down one flips the sign of the Zd part).
    """
    s, vinv, em, _ = aux
    n_l = gprime.shape[1]
    c = (2.0 * jnp.arange(n_l) + 1.0)[None, :] * gprime  # (L, n_l)
    x0c = (omega / (4.0 * jnp.pi) * jnp.where(m0, 1.0, 2.0))[:, None] * c  # x0 = x0c Lambda(mu0)
    ys = ylm_q[None] * (x0c * (1.0 + parity)[None, :])[:, None, :]  # (L, N, n_l): Xs = ys Lambda
    yd = ylm_q[None] * (x0c * (parity - 1.0)[None, :])[:, None, :]
    # M^-1 E+ W M^-1 ylm = M^-2 ylm - w/2 M^-1 ylm diag(c (1 - par)) G, G = ylm^T W M^-1 ylm
    gq = ylm_q.T @ ((w_q / mu_q)[:, None] * ylm_q)  # (n_l, n_l)
    ag = jnp.einsum("il,nlm->nim", ylm_q, (c * (1.0 - parity)[None, :])[:, :, None] * gq[None])
    f1 = ((ylm_q / mu_q[:, None])[None] - 0.5 * omega[:, None, None] * ag) / mu_q[None, :, None]
    f1 = f1 * (x0c * (1.0 + parity)[None, :])[:, None, :]
    b12 = _mm(vinv, jnp.concatenate([f1, yd / mu_q[None, :, None]], axis=2))  # (L, N, 2 n_l)
    lin = jnp.concatenate([b12[:, :, :n_l], b12[:, :, n_l:], ys,
                           ylm_u[None] * (x0c * parity[None, :])[:, None, :],
                           ylm_u[None] * x0c[:, None, :]], axis=1)
    # source function at the view cosines: w/2 sum_l c_l Lambda_l(mu) sum_i w_i Lambda_l(mu_i) (.)
    wy = w_q[:, None] * ylm_q  # (N, n_l)
    ow = (ylm_u.T[:, :, None] * wy.T[:, None, :]).reshape(n_l, -1)  # (n_l, nmu N)
    qw = 0.25 * omega[:, None]
    shape = (-1, ylm_u.shape[0], mu_q.shape[0])
    hz = jnp.concatenate([((qw * c * (1.0 + parity)[None, :]) @ ow).reshape(shape),
                          ((qw * c * (1.0 - parity)[None, :]) @ ow).reshape(shape)], axis=2)
    return lin, em, hz


def _block_tridiag_factor(low_top, diag, up_bot):
    """Matrix-only sweep of block elimination (lax.scan, differentiable) for the block-tridiagonal
    system of the boundary and continuity conditions; depends on no right-hand side, so a batch
    of right-hand sides (e.g. a vmap over the solar cosine) factors once.

    Block row r (size 2n) couples x[r-1] through ``lower_r = [low_top_r; 0]`` and x[r+1] through
    ``upper_r = [0; up_bot_r]`` (low_top[0] and up_bot[-1] unused); ``diag`` (L, 2n, 2n),
    ``low_top``, ``up_bot`` (L, n, 2n). Elimination leaves the lower-right n x n block S_r of
    each diagonal block unchanged (in the solver's sum/difference basis
    ``S_r = -(b - a e^{-kD})``, whose column-scaled condition number stays below ~3 in the
    Earth-like, thick and conservative cases tried; Gauss-Jordan with partial pivoting does not
    see a column scaling), so ``D_r^-1`` follows from ``S_r^-1`` (all layers at once, outside
    the scan) and the inverse of the Schur complement ``Z_r = P_r - Q_r S_r^-1 R_r`` by matrix
    products: one n x n Gauss-Jordan per step instead of one of size 2n. Returns
    ``(low_top, D^-1, G)`` with ``G_r = D_r^-1 upper_r``, for :func:`_block_tridiag_apply`.
    """
    n = low_top.shape[1]
    low_top = low_top.at[0].set(0.0)
    up_bot = up_bot.at[-1].set(0.0)
    s_inv = jax.vmap(inv)(diag[:, n:, n:])  # (L, n, n)
    w = _mm(s_inv, diag[:, n:, :n], nodiff=True)  # S^-1 R (unchanged by elimination)

    def fwd(g_prev, inp):
        lo, di, up, si, wi = inp
        pq = di[:n] - _mm(lo, g_prev, nodiff=True)  # (n, 2n): [P Q], the top block rows
        qsw = _mm(pq[:, n:], jnp.concatenate([si, wi], axis=1), nodiff=True)  # [Q S^-1, ..R]
        z_inv = inv(pq[:, :n] - qsw[:, n:])
        zv = _mm(z_inv, qsw[:, :n], nodiff=True)
        wz = _mm(wi, jnp.concatenate([z_inv, zv], axis=1), nodiff=True)
        right = jnp.concatenate([-zv, si + wz[:, n:]], axis=0)  # D^-1[:, n:]
        d_inv = jnp.concatenate([jnp.concatenate([z_inv, -wz[:, :n]], axis=0), right], axis=1)
        g = _mm(right, up, nodiff=True)
        return g, (d_inv, g)

    _, (d_inv, g) = jax.lax.scan(fwd, jnp.zeros((2 * n, 2 * n), diag.dtype),
                                 (low_top, diag, up_bot, s_inv, w))
    return low_top, d_inv, g


def _block_tridiag_apply(fac, rhs):
    """Solution for right-hand sides ``rhs`` (L, 2n, k) from :func:`_block_tridiag_factor`:
    two sweeps of matrix products only."""
    low_top, d_inv, g = fac
    n = low_top.shape[1]

    def fwd(y_prev, inp):
        lo, di, rh = inp
        ly = jnp.concatenate([_mm(lo, y_prev, nodiff=True), jnp.zeros_like(rh[n:])], axis=0)
        y = _mm(di, rh - ly, nodiff=True)
        return y, y

    _, y = jax.lax.scan(fwd, jnp.zeros(rhs.shape[1:], rhs.dtype), (low_top, d_inv, rhs))

    def bwd(x_next, inp):
        gi, yi = inp
        x = yi - _mm(gi, x_next, nodiff=True)
        return x, x

    _, xs = jax.lax.scan(bwd, jnp.zeros_like(y[0]), (g, y), reverse=True)
    return xs


def _block_tridiag_apply_t(fac, rhs):
    """``A^-T rhs`` from the factorisation ``A = L U`` of :func:`_block_tridiag_factor` (L: D_r
    on the diagonal, lower_r below; U: identity, G_r above): ``U^T w = rhs`` forward,
    ``L^T z = w`` backward; matrix products only."""
    low_top, d_inv, g = fac
    n = low_top.shape[1]
    g_prev = jnp.concatenate([jnp.zeros_like(g[:1]), g[:-1]], axis=0)

    def fwd(w_prev, inp):
        gp, rh = inp
        w = rh - _mm(jnp.swapaxes(gp, 0, 1), w_prev, nodiff=True)
        return w, w

    _, w = jax.lax.scan(fwd, jnp.zeros(rhs.shape[1:], rhs.dtype), (g_prev, rhs))
    lt_next = jnp.concatenate([low_top[1:], jnp.zeros_like(low_top[:1])], axis=0)

    def bwd(z_next, inp):
        di, lt, wr = inp
        lz = _mm(jnp.swapaxes(lt, 0, 1), z_next[:n], nodiff=True)
        z = _mm(jnp.swapaxes(di, 0, 1), wr - lz, nodiff=True)
        return z, z

    _, z = jax.lax.scan(bwd, jnp.zeros_like(w[0]), (d_inv, lt_next, w), reverse=True)
    return z


def _block_tridiag_matvec(low_top, diag, up_bot, x):
    """``A x`` for the block-tridiagonal A of :func:`_block_tridiag_factor` (x: (L, 2n, k))."""
    n = low_top.shape[1]
    y = _mm(diag, x)
    top = jnp.concatenate([jnp.zeros_like(x[:1, :n]), _mm(low_top[1:], x[:-1])], axis=0)
    bot = jnp.concatenate([_mm(up_bot[:-1], x[1:]), jnp.zeros_like(x[:1, :n])], axis=0)
    return y + jnp.concatenate([top, bot], axis=1)


def _block_tridiag_solve(low_top, diag, up_bot, rhs_a, rhs_b):
    """Solve the block-tridiagonal system of :func:`_block_tridiag_factor` for two sets of
    right-hand sides (L, 2n, k_a), (L, 2n, k_b) with one factorisation (e.g. the beam, batched
    over mu0, and the diffuse sources, not). Derivatives by implicit differentiation
    (``lax.custom_linear_solve``: ``dx = A^-1 (db - dA x)``, reverse mode one solve with A^T by
    the same factorisation), so neither mode differentiates through the elimination."""
    fac = jax.lax.stop_gradient(_block_tridiag_factor(low_top, diag, up_bot))

    def one(rhs):  # (one call per right-hand side: a symbolic-zero cotangent then skips it)
        return jax.lax.custom_linear_solve(
            lambda x: _block_tridiag_matvec(low_top, diag, up_bot, x), rhs,
            solve=lambda _, b: _block_tridiag_apply(fac, b),
            transpose_solve=lambda _, b: _block_tridiag_apply_t(fac, b))

    return one(rhs_a), one(rhs_b)


def _solve_mode(m, ylm_q, ylm_0, ylm_u, parity, omega, gprime, dtau, mu0, view_mu, mu_q, w_q,
                albedo_bc):
    """One azimuthal mode, three unit sources: beam (fbeam=1), fisot=1, fluor=1 (the last two
    only in mode 0). Returns TOA-up and BOA-down intensities at the view cosines (3, nmu), and
    at the quadrature nodes (3, N) for the fluxes."""
    n_layer = dtau.shape[0]
    n = mu_q.shape[0]
    m0 = m == 0
    dt = dtau.dtype
    a, b, k, aux = _mode_eigen(omega, gprime, ylm_q, parity, mu_q, w_q)
    lin, em, hz = _mode_beam_ops(omega, gprime, ylm_q, ylm_u, parity, mu_q, w_q, m0, aux)
    # beam particular solution (the part that depends on mu0: matrix products only)
    nmu = view_mu.shape[0]
    close = jnp.min(jnp.abs(mu0 * k - 1.0), axis=1) < MU0_COINCIDENCE  # (L,)
    mu0e = jnp.where(close, mu0 * (1.0 + MU0_SHIFT), mu0)
    t = jnp.einsum("nrl,l->nr", lin, ylm_0)  # (L, 3N + 2 nmu)
    coeff = mu0e[:, None] ** 2 * t[:, :n] - mu0e[:, None] * t[:, n:2 * n]
    zs = _mv(aux[0], coeff / (mu0e[:, None] ** 2 * k**2 - 1.0))
    zd = mu0e[:, None] / mu_q[None, :] * (t[:, 2 * n:3 * n] - _mv(em, zs))
    zp, zm = 0.5 * (zs + zd), 0.5 * (zs - zd)
    hz_s = _mv(hz[:, :, :n], zs)
    hz_d = _mv(hz[:, :, n:], zd)
    hz_up = hz_s + hz_d + t[:, 3 * n:3 * n + nmu]  # (L, nmu) source coefficients, beam
    hz_dn = hz_s - hz_d + t[:, 3 * n + nmu:]

    tau_cum = jnp.concatenate([jnp.zeros((1,), dt), jnp.cumsum(dtau)])
    beam_top = jnp.exp(-tau_cum[:-1] / mu0)  # (L,) beam at each layer top
    e_beam = jnp.exp(-dtau / mu0e)  # (L,) decay of the particular solution through the layer
    ek = jnp.exp(-k * dtau[:, None])  # (L, N)
    m0f = jnp.where(m0, 1.0, 0.0).astype(dt)
    refl = 2.0 * albedo_bc * m0f * (w_q * mu_q)[None, :] * jnp.ones((n, 1), dt)  # (N, N)

    # Unknowns per layer: sigma = (C+ + C-)/2, delta = (C+ - C-)/2 instead of the coefficients
    # C+- of the two scaled solutions: where k -> 0 in a thin layer the two solutions become the
    # same vector and C+- an ill-conditioned pair (cond ~ 1e7 for a conservative Rayleigh layer
    # of tau ~ 1e-4); in the sum/difference basis the system is well conditioned (~1e2). The
    # differences b - a e^{-k D}, a - b e^{-k D} are formed without cancellation from
    # b - a = k q and 1 - e^{-k D} = -expm1(-k D).
    kq = aux[3]
    om1 = -jnp.expm1(-k * dtau[:, None])[:, None, :]
    aE = a * ek[:, None, :]
    bE = b * ek[:, None, :]
    spl = a + bE  # up component at the layer top of sigma; down component at the bottom
    sbe = b + aE  # down at the top, up at the bottom
    dab = -kq + b * om1  # a - b e^{-kD}: of delta, up at the top / -(down at the bottom)
    dbe = kq + a * om1  # b - a e^{-kD}: of delta, down at the top / -(up at the bottom)
    # Block row r: [I- continuity at the top of layer r ; I+ continuity at the bottom of layer r]
    diag_top = jnp.concatenate([sbe, dbe], axis=2)  # (L, N, 2N)
    diag_bot = jnp.concatenate([sbe, -dbe], axis=2)
    diag_bot = diag_bot.at[-1].set(jnp.concatenate([sbe[-1] - _mm(refl, spl[-1]),
                                                     -dbe[-1] + _mm(refl, dab[-1])], axis=1))
    diag = jnp.concatenate([diag_top, diag_bot], axis=1)  # (L, 2N, 2N)
    low_top = -jnp.concatenate([jnp.roll(spl, 1, axis=0), -jnp.roll(dab, 1, axis=0)], axis=2)
    up_bot = -jnp.concatenate([jnp.roll(spl, -1, axis=0), jnp.roll(dab, -1, axis=0)], axis=2)

    # Source-function integration at the user cosines: kernels of the homogeneous solutions
    # (independent of mu0), contracted with the coefficients of all layers in one product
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

    mu = view_mu[None, :]  # (1, nmu)
    d = dtau[:, None]  # (L, 1)
    kk = k[:, None, :]  # (L, 1, N)
    dd = d[:, :, None]
    muu = mu[:, :, None]
    # (1 - e^{-(k + 1/mu) D}) / (1 + k mu) = D/mu * phi1((k + 1/mu) D)
    same_dir = dd / muu * phi1((kk + 1.0 / muu) * dd)
    opp_dir = dd / muu * exp_diff_ratio(kk * dd, dd / muu)
    att_top = jnp.exp(-tau_cum[:-1, None] / mu)  # (L, nmu)
    att_all = jnp.exp(-tau_cum[-1] / mu)[0]  # (nmu,)
    att_bot = jnp.exp(-(tau_cum[-1] - tau_cum[1:, None]) / mu)
    # up: C+ with decaying-downward solution integrates as same_dir; C- as opp_dir
    # (kernels of C+, C-) -> (kernels of sigma, delta) = (K+ + K-, K+ - K-)
    sd = lambda kp, km: jnp.concatenate([kp + km, kp - km], axis=2)
    k_up = att_top[:, :, None] * sd(h_d_up * same_dir, h_u_up * opp_dir)
    k_dn = att_bot[:, :, None] * sd(h_d_dn * opp_dir, h_u_dn * same_dir)
    k_up = jnp.transpose(k_up, (1, 0, 2)).reshape(view_mu.shape[0], -1)  # (nmu, L 2N)
    k_dn = jnp.transpose(k_dn, (1, 0, 2)).reshape(view_mu.shape[0], -1)
    top_q = jnp.concatenate([spl[0], dab[0]], axis=1)  # (N, 2N): up intensity at TOA per coef
    bot_q = jnp.concatenate([spl[-1], -dab[-1]], axis=1)  # down intensity at BOA
    wmu2 = 2.0 * (w_q * mu_q)

    def homogeneous(coef):  # (L, 2N, J) -> TOA up / BOA down at view cosines and nodes
        flat = coef.reshape(-1, coef.shape[-1])
        return k_up @ flat, k_dn @ flat, _mm(top_q, coef[0]), _mm(bot_q, coef[-1])

    # Beam (unit fbeam): the only part that depends on mu0
    zpb = zp * beam_top[:, None]  # particular at layer top
    zmb = zm * beam_top[:, None]
    zpb_bot = zpb * e_beam[:, None]
    zmb_bot = zmb * e_beam[:, None]
    rhs_top = jnp.concatenate([jnp.zeros((1, n), dt), zmb_bot[:-1]], axis=0) - zmb  # (L, N)
    rhs_bot = jnp.concatenate([zpb[1:], jnp.zeros((1, n), dt)], axis=0) - zpb_bot
    surf_beam = albedo_bc * m0f * mu0 * jnp.exp(-tau_cum[-1] / mu0) / jnp.pi
    rhs_bot = rhs_bot.at[-1].set(surf_beam - zpb_bot[-1] + _mv(refl, zmb_bot[-1]))
    beam_rhs = jnp.concatenate([rhs_top, rhs_bot], axis=1)  # (L, 2N)
    # diffuse sources (isotropic radiance at the top, isotropic radiance leaving the surface):
    # no mu0 in them either
    d_rhs = jnp.zeros((n_layer, 2 * n, 2), dt).at[0, :n, 0].set(m0f).at[-1, n:, 1].set(m0f)
    # one factorisation (no mu0 in it: shared by a mu0 batch) for the beam and diffuse sources
    coef_b, coef_d = _block_tridiag_solve(low_top, diag, up_bot, beam_rhs[:, :, None], d_rhs)
    toa_b, boa_b, top_b, bot_b = homogeneous(coef_b)
    toa_d, boa_d, top_d, bot_d = homogeneous(coef_d)
    i_surf_d = m0f * albedo_bc * (wmu2 @ bot_d) + jnp.stack([jnp.zeros((), dt), m0f])
    toa_d = toa_d + att_all[:, None] * i_surf_d[None, :]
    boa_d = boa_d + att_all[:, None] * jnp.stack([m0f, jnp.zeros((), dt)])[None, :]

    beam_int_up = mu0e[:, None] / (mu0e[:, None] + mu) * (-jnp.expm1(-d * (1.0 / mu0e[:, None]
                                                                            + 1.0 / mu)))
    beam_int_dn = d / mu * exp_diff_ratio(d / mu0e[:, None], d / mu)
    top_b = top_b[:, 0] + zpb[0]
    bot_b = bot_b[:, 0] + zmb_bot[-1]
    i_surf_b = m0f * albedo_bc * (wmu2 @ bot_b) + surf_beam
    toa_b = (toa_b[:, 0] + att_all * i_surf_b
             + jnp.sum(att_top * beam_top[:, None] * hz_up * beam_int_up, axis=0))
    boa_b = boa_b[:, 0] + jnp.sum(att_bot * beam_top[:, None] * hz_dn * beam_int_dn, axis=0)

    cat = lambda x_b, x_d: jnp.concatenate([x_b[None, :], x_d.T], axis=0)  # (3, .)
    return cat(toa_b, toa_d), cat(boa_b, boa_d), cat(top_b, top_d), cat(bot_b, bot_d)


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
    guard = SSA_GUARD if jnp.finfo(dt).eps < 1e-10 else SSA_GUARD_F32
    omega_g = omega_s * (1.0 - guard)

    ylm_q = assoc_legendre(mu_q, nstr, n_modes)  # (M, n_l, N)
    ylm_0 = assoc_legendre(mu0, nstr, n_modes)  # (M, n_l)
    ylm_u = assoc_legendre(view_mu, nstr, n_modes)  # (M, n_l, nmu)
    ls = np.arange(nstr)
    ms = np.arange(n_modes)
    parity = jnp.asarray((-1.0) ** (ls[None, :] + ms[:, None]), dt)  # (M, n_l)

    def one(m, yq, y0, yu, par):
        return _solve_mode(m, yq.T, y0, yu.T, par, omega_g, gprime, tau_s, mu0, view_mu, mu_q,
                           w_q, albedo_bc)

    mode_in = (jnp.arange(n_modes), ylm_q, ylm_0, ylm_u, parity)
    if MODE_CHUNK < n_modes and tau.shape[0] * nstr**2 >= MODE_CHUNK_FROM:
        toa_m, boa_m, q_top, q_bot = jax.lax.map(lambda t: one(*t), mode_in,
                                                 batch_size=MODE_CHUNK)
    else:
        toa_m, boa_m, q_top, q_bot = jax.vmap(one)(*mode_in)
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
        # the truncated phase function's single scattering, as the modes solved contain it
        modes = (ylm_0, ylm_u, parity, cosm) if n_modes < nstr else None
        corr_up, corr_dn = _nt_corrections(pmom, gprime, f, ssa, omega_s, tau, tau_s, phase_up,
                                           phase_dn, mu0, view_mu, dphi_rad, nstr=nstr,
                                           modes=modes)
        out["toa_up_I"] = out["toa_up_I"].at[0].add(corr_up)
        out["boa_down_I"] = out["boa_down_I"].at[0].add(corr_dn)
    return out


def _nt_corrections(pmom, gprime, f, ssa, omega_s, tau, tau_s, phase_up, phase_dn, mu0, view_mu,
                    dphi_rad, *, nstr, modes=None):
    """TMS (up and down) and IMS (down, aureole) corrections, as DISORT 2.0 (STWL sec. 3.6).

    ``modes = (ylm_0, ylm_u, parity, cosm)`` when only ``n_modes < nstr`` azimuthal modes were
    solved: the single scattering of the truncated phase function that TMS subtracts is then
    the part those modes hold (addition theorem, ``P_l(cos Theta) = sum_m (2 - delta_m0)
    Lambda_l^m(mu) Lambda_l^m(mu') cos(m dphi)``), so the correction replaces exactly what the
    solution contains; with all modes the sum equals the Legendre series."""
    dt = tau.dtype
    tau_cum_s = jnp.concatenate([jnp.zeros((1,), dt), jnp.cumsum(tau_s)])
    n_l = nstr
    c = (2.0 * jnp.arange(n_l) + 1.0)[None, :] * gprime  # (L, n_l)
    corr = []
    cos_up = _safe_cos(mu0, view_mu, dphi_rad, 1.0)
    cos_dn = _safe_cos(mu0, view_mu, dphi_rad, -1.0)
    if modes is not None:
        ylm_0, ylm_u, parity, cosm = modes  # (M, n_l), (M, n_l, nmu), (M, n_l), (M, nphi)
        wm_dn = jnp.where(jnp.arange(ylm_0.shape[0]) == 0, 1.0, 2.0)[:, None] * ylm_0
        # up: directions +mu and -mu0, Lambda(-mu0) = parity Lambda(mu0)
        weights = (wm_dn * parity, wm_dn)
    for i, (cth, ph_exact) in enumerate(((cos_up, phase_up), (cos_dn, phase_dn))):
        if modes is None:
            phasm = jnp.einsum("nl,lpu->npu", c, legendre(cth, n_l))  # legendre: (n_l, nphi, nmu)
        else:
            phasm = jnp.einsum("nl,ml,mlu,mp->npu", c, weights[i], ylm_u, cosm)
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
