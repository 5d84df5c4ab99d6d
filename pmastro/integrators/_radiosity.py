"""Volumetric radiosity (the zonal method) for isotropically scattering media on a cell grid."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..lights import EnvironmentLight
from ..media import Grid, Homogeneous
from ..phase import Isotropic
from ._base import AbstractIntegrator
from ._deterministic import SingleScattering, _check_n, _one_minus_exp_over

_BIG = 1e30
# the 27 offsets of a cell's 3x3x3 neighbourhood, x fastest (matches the [z, y, x] flat index)
_NEAR = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"),
                 -1).reshape(-1, 3)[:, ::-1].copy()      # (27, 3) as (dx, dy, dz)
_SELF = 13                                                # index of (0, 0, 0) in _NEAR
_KAPPA_K = 4                                              # tabulated geometry factors


def _fibonacci_directions(n: int, dtype):
    """``n`` near-uniform unit vectors (a Fibonacci spiral), each of weight 4 pi / n."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * k
    s = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    return jnp.asarray(np.stack([s * np.cos(phi), s * np.sin(phi), z], -1), dtype)


def _box_hits(dirs, lo, hi):
    """Entry/exit distances ``(t_in, t_out)`` of rays from the origin along ``dirs`` (D, 3)
    through the boxes ``[lo, hi]`` (B, 3): arrays (B, D); a miss has ``t_out <= t_in``."""
    d = dirs[None, :, :]
    nz = jnp.abs(d) > 1e-12
    safe = jnp.where(nz, d, 1.0)
    ta = lo[:, None, :] / safe
    tb = hi[:, None, :] / safe
    inside = (lo[:, None, :] <= 0.0) & (hi[:, None, :] > 0.0)
    t_lo = jnp.where(nz, jnp.minimum(ta, tb), jnp.where(inside, -_BIG, _BIG))
    t_hi = jnp.where(nz, jnp.maximum(ta, tb), jnp.where(inside, _BIG, -_BIG))
    t_in = jnp.maximum(jnp.max(t_lo, -1), 0.0)
    t_out = jnp.min(t_hi, -1)
    return t_in, t_out


def _sinhc_cell(sig, e, h, r):
    """Transmittance part of the mean over the receiving cell (u in [-h/2, h/2]^3) of
    r^2 exp(-sig (|c + u| - r)) / |c + u|^2 (the geometric part is ``kappa``):
    prod_a sinh(z_a)/z_a with z_a = sig e_a h_a / 2 (exact for the linear variation of the
    optical depth across the cell) times 1 + sig sum_a h_a^2 (5 e_a^2 - 1) / (24 r) (the
    second-order cross term of 1/|y|^2 and exp(-sig |y|)). sig (K, n_wl), e (K, 3) unit
    directions, r (K,) -> (K, n_wl)."""
    z = 0.5 * sig[:, None, :] * (jnp.abs(e) * h[None, :])[:, :, None]      # (K, 3, n_wl)
    small = z < 1e-3
    zs = jnp.where(small, 1.0, z)
    # sinh(z)/z via exp(-z) to stay finite for large z; only the ratio to exp(-sig r) matters
    val = jnp.where(small, 1.0 + z * z / 6.0, -jnp.expm1(-2.0 * zs) / (2.0 * zs) * jnp.exp(zs))
    cross = jnp.sum(h[None, :] ** 2 * (5.0 * e * e - 1.0), -1) / (24.0 * r)
    return jnp.prod(val, axis=1) * (1.0 + sig * cross[:, None])


class VolumetricRadiosity(AbstractIntegrator):
    r"""Volumetric radiosity (zonal method; Rushmeier & Torrance 1987, "The zonal method for
    calculating light intensities in the presence of a participating medium", SIGGRAPH) for
    media with isotropic scattering, with the single-scattering term split off and done exactly.

    **Unknown.** With an isotropic phase function the in-scattered radiance
    ``S(x) = int p L dw = (1/4pi) int L(x, w) dw`` [W m^-2 sr^-1 nm^-1] does not depend on
    direction. It obeys (volume form of the RTE, no surfaces)

        S(x) = S1(x) + (1/4pi) int_V T(x, y) [sigma_s(y) S(y) + eps(y)] / |x - y|^2 dV(y),

    where ``S1 = sum_l (1/4pi) L_l T_l`` is the in-scattered radiance of the point/directional
    lights reached directly, ``T`` the transmittance, ``sigma_s`` [1/m] and ``eps`` the emission
    [W m^-3 sr^-1 nm^-1]; ``T sigma_s S / r^2 dV`` is the radiance [W m^-2 sr^-1 nm^-1] times
    solid angle ``dV / r^2`` that a volume element at ``y`` sends to ``x``. The single-scattered
    part ``S1`` is sharp (shadows, the 1/r^2 of a star), so it is never put on the cell grid:
    the camera ray gathers it exactly with :class:`SingleScattering`. Only the multiply
    scattered part ``S_ms = S - S1``, which is smooth, is represented on ``cells^3`` cells:

        S_ms_i = sum_j G_ij (q_j + sigma_s_j S_ms_j),     q_j = <sigma_s S1 + eps>_j,

    with cell averages ``<.>_j`` over ``subsamples^3`` midpoint sub-points of cell ``j`` and
    ``sigma_s_j`` the cell-averaged coefficient; ``S_ms_i`` is the value at the cell centre
    ``c_i`` (the source is taken constant over each cell ``j``).

    **Form factors** ``G_ij = (1/4pi) int_{cell j} T(c_i, y) / |c_i - y|^2 dV`` [m]:

    - near field (``j`` in the 3x3x3 neighbourhood of ``i``, where the 1/r^2 singularity sits):
      exact in the radial variable. Along each of ``directions`` Fibonacci directions ``w``
      from ``c_i`` (weight 4pi/D), ``int_{t_in}^{t_out} exp(-tau(t)) dt`` is
      ``exp(-tau(t_in)) (1 - exp(-sigma_j (t_out - t_in))) / sigma_j`` in the cell-constant
      field, with ``tau(t_in) = sigma_i t_exit + (sigma_i + sigma_j)/2 (t_in - t_exit)``
      (``t_exit``: where the ray leaves cell ``i``; the middle part is exact for face
      neighbours). For the self cell this is ``(1/D) sum_w (1 - exp(-sigma_i l(w))) / sigma_i``
      with ``l`` the distance to the cell's boundary: no singular quadrature anywhere.
    - far field: ``V_j T(c_i, c_j) kappa(o) t_j / (4pi |c_i - c_j|^2)``: ``T`` marched from
      centre to centre through the extinction averaged over the ``(2 cells)^3`` children of the
      cells (piecewise constant, nearest-child samples every half cell or closer; on
      nebula-shell at 8^3 cells this cuts the image error from 0.095 to 0.063 against marching
      the cell averages themselves); ``kappa(o)`` the exact mean
      of ``|c_i - c_j|^2 / |c_i - y|^2`` over the receiving cell (6^3-point Gauss-Legendre for
      offsets up to 4 cells, its second-order expansion beyond); ``t_j`` the mean of the
      transmittance variation across the receiving cell, ``prod_a sinh(z_a)/z_a``
      (``z_a = sigma_j e_a h_a / 2``) times the second-order 1/r^2-exp cross term. Without
      ``kappa`` and ``t_j`` the midpoint rule underestimates the row sums by O(h) (1 % on a
      homogeneous cube with sigma h = 0.5); with them they match the exact collision
      probabilities to 1e-4.

    **Solve.** Jacobi/Neumann series ``S^{k+1} = G (q + sigma_s S^k)`` from ``S^0 = 0`` (the
    k-th iterate is exactly scattering orders 2..k+1), stopped when
    ``||S^{k+1} - S^k||_2 <= tol ||S^{k+1}||_2`` or at ``max_iter`` (a ``lax.scan`` with
    masking, so ``jax.grad`` flows through it). It converges because the iteration matrix
    ``G diag(sigma_s)`` has row sums ``sum_j G_ij sigma_s_j <= albedo_max * P_i(collide before
    leaving the box) < 1``: its spectral radius is below the largest albedo.
    ``prepare`` returns the iterations used and the final relative change.

    **Gather.** A camera ray gets ``SingleScattering(num_steps, light_cache=light_cache)``
    (single scattering and emission, as that class computes them) plus
    ``int T sigma_s(x) S_ms(x) dt`` by ``num_steps`` midpoint steps through the fine medium
    (exponential integration within a step), ``S_ms`` interpolated trilinearly between cell
    centres (clamped to the edge value in the outer half cell).

    The remaining discretisation error (measured order on nebula-shell: 1.33 over all-pairs
    4^3..16^3, 0.89 over 8^3..32^3 with 32^3 by coarse-to-fine) comes
    from the cell-constant source and cell-averaged coefficients where the density varies
    within a cell (the shell is about one 8^3 cell thick).

    **Cost.** All pairs: ``cells^6`` factors, memory ``8 cells^6 n_wl`` bytes (float64),
    build time ~ ``cells^7`` (one transmittance march per pair), ``cells^6`` per iteration.
    ``coarse_to_fine`` (default "auto": used when ``cells^6 > max_pairs``) is a two-level
    scheme for even ``cells``: fine cells exchange with the fine cells of their parent's 3x3x3
    coarse neighbourhood (216 each) by fine factors, and with everything farther through the
    coarse level (``cells/2``, all pairs): ``S_i = sum_{near} G_ij (q_j + sigma_s_j S_j) +
    F_{P(i)}``, ``F = G^c_far R(q + sigma_s S)`` with ``R`` the mean over the 8 children. The
    far field is taken at the parent's centre (constant over its 8 children); fine pairs beyond
    one cell use the far-field formula with 12 transmittance samples. Memory
    ``~ 216 cells^3 + (cells/2)^6``; iterated like the all-pairs system.

    **Discretisation error** (of the multiply scattered part only: gather steps and the
    single-scattering light cache add theirs, which are those of :class:`SingleScattering`):
    :meth:`error_estimate` renders with ``cells`` and ``cells // 2`` and returns the
    Richardson estimate ``||I_N - I_{N/2}|| / (2^p - 1)``, by default ``p = 1`` (a conservative
    bound: the measured order on nebula-shell is reported in benchmarks/RESULTS_radiosity.md).

    ``check`` accepts a ``Grid`` or a bounded ``Homogeneous`` medium that scatters with an
    ``Isotropic`` phase function, with point/directional lights; emission is a source.
    Surfaces and environment lights are refused (the cells exchange no energy with them).
    """

    cells: int = eqx.field(static=True)
    num_steps: int = eqx.field(static=True)
    subsamples: int = eqx.field(static=True)
    directions: int = eqx.field(static=True)
    tol: float = eqx.field(static=True)
    max_iter: int = eqx.field(static=True)
    coarse_to_fine: bool | str = eqx.field(static=True)
    max_pairs: int = eqx.field(static=True)
    single: SingleScattering

    deterministic = True

    def __init__(self, cells: int = 16, num_steps: int = 128, *, subsamples: int = 4,
                 directions: int = 1024, tol: float = 1e-6, max_iter: int = 200,
                 coarse_to_fine: bool | str = "auto", max_pairs: int = 16 ** 6,
                 light_cache: int | str | None = "auto"):
        self.cells = _check_n("VolumetricRadiosity.cells", cells)
        if self.cells < 2:
            raise ValueError(f"VolumetricRadiosity.cells={cells!r} must be >= 2.")
        self.num_steps = _check_n("VolumetricRadiosity.num_steps", num_steps)
        self.subsamples = _check_n("VolumetricRadiosity.subsamples", subsamples)
        if self.subsamples % 2:
            raise ValueError(f"VolumetricRadiosity.subsamples={subsamples!r} must be even (the "
                             "transmittance field is averaged over the 8 children of a cell).")
        self.directions = _check_n("VolumetricRadiosity.directions", directions)
        if not isinstance(tol, (float, int)) or not 0.0 < float(tol) < 1.0:
            raise ValueError(f"VolumetricRadiosity.tol={tol!r} must be a float in (0, 1).")
        self.tol = float(tol)
        self.max_iter = _check_n("VolumetricRadiosity.max_iter", max_iter)
        self.max_pairs = _check_n("VolumetricRadiosity.max_pairs", max_pairs)
        if coarse_to_fine not in ("auto", True, False):
            raise ValueError(f"VolumetricRadiosity.coarse_to_fine={coarse_to_fine!r}; allowed: "
                             "'auto', True, False.")
        self.coarse_to_fine = coarse_to_fine
        if self.two_level:
            if self.cells % 2:
                raise ValueError(f"VolumetricRadiosity.cells={cells} must be even for the "
                                 "coarse-to-fine scheme.")
            if (self.cells // 2) ** 6 > self.max_pairs:
                raise ValueError(
                    f"VolumetricRadiosity.cells={cells}: even the coarse level "
                    f"({self.cells // 2}^3 cells, {(self.cells // 2) ** 6} pairs) exceeds "
                    f"max_pairs={self.max_pairs}; use cells <= "
                    f"{2 * int(round(self.max_pairs ** (1 / 6)))} or raise max_pairs.")
        elif self.cells ** 6 > self.max_pairs and coarse_to_fine is False:
            raise ValueError(f"VolumetricRadiosity.cells={cells} needs {self.cells ** 6} "
                             f"all-pairs factors > max_pairs={self.max_pairs}; use "
                             "coarse_to_fine='auto' or raise max_pairs.")
        self.single = SingleScattering(num_steps, light_cache=light_cache)

    @property
    def two_level(self) -> bool:
        if self.coarse_to_fine == "auto":
            return self.cells ** 6 > self.max_pairs
        return bool(self.coarse_to_fine)

    @property
    def pair_count(self) -> int:
        """The cell pairs whose factors ``prepare`` builds: ``cells^6`` for all pairs, ``216
        cells^3 + (cells/2)^6`` coarse-to-fine (the docstring's Cost). The build's time is
        about proportional to it (nebula-shell, one core, two runs: 0.5-1.4 s per million
        pairs from 8^3 to 24^3; the 24^3 two-level build took 0.47 and 0.37 of the 16^3
        all-pairs one, the pair counts' ratio 0.36; benchmarks/scripts/radiosity_pair_cost.py,
        benchmarks/RESULTS_report.md), which ``method="auto"`` uses to predict a rung's
        cost across the change of scheme."""
        if self.two_level:
            return 216 * self.cells ** 3 + (self.cells // 2) ** 6
        return self.cells ** 6

    # -- input checks ----------------------------------------------------------------------
    def check(self, scene):
        m = scene.medium
        if m is None:
            raise TypeError("VolumetricRadiosity needs a medium in the scene.")
        if not isinstance(m, (Grid, Homogeneous)):
            raise TypeError(f"VolumetricRadiosity supports Grid and Homogeneous media, got "
                            f"{type(m).__name__}.")
        if not m.scatters:
            raise TypeError("VolumetricRadiosity: the medium does not scatter; use "
                            "EmissionAbsorption.")
        for s in m.species:
            if s.scatters and not isinstance(s.phase, Isotropic):
                raise TypeError(f"VolumetricRadiosity needs an Isotropic phase function, the "
                                f"medium has {type(s.phase).__name__}; use PathTracer.")
        box = np.asarray(m.bounds)
        if not np.all(np.isfinite(box)):
            raise TypeError("VolumetricRadiosity needs a medium with finite bounds (the cells "
                            f"cover them), got bounds={box.tolist()}.")
        if scene.surface is not None:
            raise TypeError("VolumetricRadiosity does not model surfaces; remove "
                            "Scene.surface or use PathTracer.")
        if any(isinstance(li, EnvironmentLight) for li in scene.lights):
            raise TypeError("VolumetricRadiosity does not model environment lights; use "
                            "PathTracer.")
        self.single.check(scene)

    # -- cell fields -----------------------------------------------------------------------
    def _grid_geometry(self, box, n):
        lo = box[0]
        h = (box[1] - box[0]) / n
        idx = np.stack(np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij"),
                       -1).reshape(-1, 3)[:, ::-1]        # (C, 3) as (ix, iy, iz), x fastest
        centres = lo[None, :] + (jnp.asarray(idx, box.dtype) + 0.5) * h[None, :]
        return h, idx, centres

    def _cell_fields(self, scene, ss_prep, centres, h):
        """Cell averages of sigma_t, sigma_s and q = sigma_s S1 + eps: each (C, n_wl)."""
        medium = scene.medium
        m = self.subsamples
        a = (np.arange(m) + 0.5) / m - 0.5
        sub = np.stack(np.meshgrid(a, a, a, indexing="ij"), -1).reshape(-1, 3)
        sub = jnp.asarray(sub, h.dtype) * h[None, :]            # (m^3, 3)
        up = jnp.array([0.0, 0.0, 1.0], h.dtype)

        def at_point(x):
            st = scene.spectrum(medium.sigma_t(x))
            ss = scene.spectrum(medium.sigma_s(x))
            q = ss * self.single._direct(scene, ss_prep, x, up)
            if medium.emits:
                q = q + scene.spectrum(medium.emission(x))
            return st, ss, q

        k = m // 2

        def cell(c):
            st, ss, q = jax.vmap(lambda o: at_point(c + o))(sub)
            # sub-points are ordered [x, y, z]; the 8 children of the cell -> [cz, cy, cx]
            ch = st.reshape(2, k, 2, k, 2, k, -1).mean(axis=(1, 3, 5))
            return st.mean(0), ss.mean(0), q.mean(0), jnp.transpose(ch, (2, 1, 0, 3))

        st, ss, q, ch = jax.lax.map(cell, centres, batch_size=64)
        n = round(centres.shape[0] ** (1 / 3))
        # children on the (2n)^3 grid, [z, y, x] flat
        ch = ch.reshape(n, n, n, 2, 2, 2, -1).transpose(0, 3, 1, 4, 2, 5, 6)
        return st, ss, q, ch.reshape((2 * n) ** 3, -1)

    # -- form factors ----------------------------------------------------------------------
    def _near_tables(self, h):
        """Direction tables for the 27 near offsets: t_exit (D,), t_in, t_out (27, D)."""
        dirs = _fibonacci_directions(self.directions, h.dtype)
        off = jnp.asarray(_NEAR, h.dtype) * h[None, :]
        t_in, t_out = _box_hits(dirs, off - 0.5 * h[None, :], off + 0.5 * h[None, :])
        t_exit = t_out[_SELF]
        return t_exit, t_in, t_out

    def _near_factors(self, tables, sig_i, sig_nb):
        """G to the 27 neighbours of one cell: sig_i (n_wl,), sig_nb (27, n_wl) -> (27, n_wl)."""
        t_exit, t_in, t_out = tables
        length = jnp.clip(t_out - t_in, 0.0, None)               # (27, D); 0 on a miss
        mid = jnp.clip(t_in - t_exit[None, :], 0.0, None)
        sig_mid = 0.5 * (sig_i[None, :] + sig_nb)                 # (27, n_wl)
        tau_in = (sig_i[None, None, :] * t_exit[None, :, None]
                  + sig_mid[:, None, :] * mid[:, :, None])
        tau_in = jnp.where(jnp.arange(27)[:, None, None] == _SELF, 0.0, tau_in)
        f = _one_minus_exp_over(sig_nb[:, None, :], length[:, :, None])
        return jnp.mean(jnp.exp(-tau_in) * f, axis=1)

    def _neighbour_index(self, idx, n, offsets):
        """Flat index of ``idx + offsets`` per cell (C, K); C (out of range) off the grid."""
        j = idx[:, None, :] + offsets
        ok = np.all((j >= 0) & (j < n), -1)
        flat = (j[..., 2] * n + j[..., 1]) * n + j[..., 0]
        return np.where(ok, flat, n ** 3)

    def _march_tau(self, sig_t, lo, h, n, a, b, n_s):
        """Optical depth between points a (.., 3) and b (.., 3) through the piecewise-constant
        field ``sig_t`` ((n^3, n_wl), cells of size ``h``), ``n_s`` midpoint samples."""
        s = (jnp.arange(n_s, dtype=h.dtype) + 0.5) / n_s
        p = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]
        c = jnp.clip(jnp.floor((p - lo[None, None, :]) / h[None, None, :]).astype(jnp.int32),
                     0, n - 1)
        flat = (c[..., 2] * n + c[..., 1]) * n + c[..., 0]
        dist = jnp.linalg.norm(b - a, axis=-1)
        return jnp.mean(sig_t[flat], axis=-2) * dist[..., None]

    def _geometry_factor(self, h, off):
        """kappa = (1/V) int_{cell at offset off} |y|^-2 dV / |c|^-2 for offsets (.., 3) in
        cells: tensor Gauss-Legendre (6^3 nodes) for Chebyshev distance <= _KAPPA_K and the
        second-order expansion 1 + sum_a h_a^2 (8 x_a^2 / r^4 - 2 / r^2) / 24 beyond it
        (relative error < 1e-4 at distance 4 cells). Translation invariant (uniform cells)."""
        K = _KAPPA_K
        a = np.arange(-K, K + 1)
        tab_off = np.stack(np.meshgrid(a, a, a, indexing="ij"), -1).reshape(-1, 3)[:, ::-1]
        xg, wg = np.polynomial.legendre.leggauss(6)
        u = np.stack(np.meshgrid(xg, xg, xg, indexing="ij"), -1).reshape(-1, 3) * 0.5
        w = (wg[:, None, None] * wg[None, :, None] * wg[None, None, :]).reshape(-1) / 8.0
        safe = np.where(np.max(np.abs(tab_off), -1) >= 2, 1, 0)[:, None]
        c = jnp.asarray(tab_off * safe + (1 - safe) * np.array([K + 1, 0, 0]), h.dtype) * \
            h[None, :]
        y = c[:, None, :] + jnp.asarray(u, h.dtype)[None] * h[None, None, :]
        mean_inv = jnp.sum(jnp.asarray(w, h.dtype)[None] / jnp.sum(y * y, -1), -1)
        table = mean_inv * jnp.sum(c * c, -1)
        x = jnp.asarray(off, h.dtype) * h[None, :]
        r2 = jnp.sum(x * x, -1)
        r2 = jnp.where(r2 > 0, r2, 1.0)
        hh = (h * h)[None, :]
        asym = 1.0 + jnp.sum(hh * (8.0 * x * x / r2[..., None] ** 2 - 2.0 / r2[..., None]),
                             -1) / 24.0
        o = np.asarray(off) if not isinstance(off, jax.Array) else off
        inside = jnp.max(jnp.abs(o), -1) <= K
        flat = ((jnp.clip(o[..., 2], -K, K) + K) * (2 * K + 1)
                + (jnp.clip(o[..., 1], -K, K) + K)) * (2 * K + 1) + jnp.clip(o[..., 0], -K, K) + K
        return jnp.where(inside, table[flat], asym)

    def _all_pairs(self, sig_t, sig_fine, h, idx, centres, n, box):
        """Full factor matrix (n_wl, C, C); far-field transmittance marched through
        ``sig_fine``, the extinction averaged over the (2n)^3 children (spacing h/2)."""
        vol = jnp.prod(h)
        n_s = int(np.ceil(2.0 * np.sqrt(3.0) * n)) + 1
        tables = self._near_tables(h)
        nb = jnp.asarray(self._neighbour_index(idx, n, _NEAR[None]))      # (C, 27)
        sig_pad = jnp.concatenate([sig_t, jnp.zeros_like(sig_t[:1])], 0)
        lo = box[0]
        idx_j = jnp.asarray(idx)

        def row(args):
            ci, sig_i, nb_i, ii = args
            tau = self._march_tau(sig_fine, lo, 0.5 * h, 2 * n,
                                  jnp.broadcast_to(ci, centres.shape), centres, n_s)
            d = centres - ci[None, :]
            r2 = jnp.sum(d * d, -1)
            r2 = jnp.where(r2 > 0, r2, 1.0)
            kappa = self._geometry_factor(h, idx_j - ii[None, :])
            g = vol / (4.0 * jnp.pi) * jnp.exp(-tau) * (kappa / r2)[:, None]
            g = g * _sinhc_cell(sig_t, d / jnp.sqrt(r2)[:, None], h, jnp.sqrt(r2))
            near = self._near_factors(tables, sig_i, sig_pad[nb_i])
            return g.at[nb_i].set(near, mode="drop")                    # (C, n_wl)

        G = jax.lax.map(row, (centres, sig_t, nb, idx_j), batch_size=16)   # (C, C, n_wl)
        return jnp.moveaxis(G, -1, 0)

    # -- solve -----------------------------------------------------------------------------
    def _iterate(self, step, q):
        """Neumann/Jacobi series: x <- step(x) from 0, masked after convergence."""
        def body(carry, _):
            x, done, it, res = carry
            x_new = step(x)
            num = jnp.sqrt(jnp.sum((x_new - x) ** 2))
            den = jnp.sqrt(jnp.sum(x_new ** 2))
            r = num / jnp.where(den > 0, den, 1.0)
            x_out = jnp.where(done, x, x_new)
            it = jnp.where(done, it, it + 1)
            res = jnp.where(done, res, r)
            done = done | (r <= self.tol)
            return (x_out, done, it, res), None

        init = (jnp.zeros_like(q), jnp.asarray(False), jnp.asarray(0), jnp.asarray(1.0, q.dtype))
        (x, _, it, res), _ = jax.lax.scan(body, init, None, length=self.max_iter)
        return x, it, res

    def solve(self, scene, ss_prep=None):
        """Cell solution: dict with ``S_ms`` (C, n_wl) at the cell centres ([z, y, x] flat),
        ``sigma_t``, ``sigma_s``, ``q`` cell fields, ``iterations``, ``residual``, ``pairs``."""
        medium = scene.medium
        box = medium.bounds
        n = self.cells
        h, idx, centres = self._grid_geometry(box, n)
        sig_t, sig_s, q, sig_fine = self._cell_fields(scene, ss_prep, centres, h)
        if not self.two_level:
            G = self._all_pairs(sig_t, sig_fine, h, idx, centres, n, box)           # (n_wl, C, C)

            def step(x):
                src = (q + sig_s * x).T                                    # (n_wl, C)
                return jnp.einsum("wij,wj->iw", G, src)

            S, it, res = self._iterate(step, q)
            return dict(S_ms=S, sigma_t=sig_t, sigma_s=sig_s, q=q, iterations=it,
                        residual=res, pairs=jnp.asarray(n ** 6))
        return self._solve_two_level(box, n, h, idx, centres, sig_t, sig_s, q, sig_fine)

    def _solve_two_level(self, box, n, h, idx, centres, sig_t, sig_s, q, sig_fine):
        nc = n // 2
        C = n ** 3
        parent_idx = idx // 2
        parent = (parent_idx[:, 2] * nc + parent_idx[:, 1]) * nc + parent_idx[:, 0]   # (C,)
        counts = np.bincount(parent, minlength=nc ** 3).astype(float)

        def restrict(v):                                                   # (C, w) -> (Cc, w)
            return jax.ops.segment_sum(v, jnp.asarray(parent), num_segments=nc ** 3) / \
                jnp.asarray(counts, v.dtype)[:, None]

        # coarse level: all pairs on the restricted fields, near (<= 1 coarse cell) removed
        hc, idx_c, centres_c = self._grid_geometry(box, nc)
        sig_tc = restrict(sig_t)
        Gc = self._all_pairs(sig_tc, sig_t, hc, idx_c, centres_c, nc, box)
        near_c = self._neighbour_index(idx_c, nc, _NEAR[None])
        rows = np.repeat(np.arange(nc ** 3)[:, None], 27, 1)
        okc = near_c < nc ** 3
        Gc_far = Gc.at[:, rows[okc], near_c[okc]].set(0.0)

        # fine near field: the 216 children of the parent's 27 coarse neighbours
        a = np.arange(-2, 4)
        A = np.stack(np.meshgrid(a, a, a, indexing="ij"), -1).reshape(-1, 3)[:, ::-1]
        par = idx % 2                                                      # (C, 3)
        offs = A[None, :, :] - par[:, None, :]                             # (C, 216, 3)
        nb = self._neighbour_index(idx, n, offs)                           # (C, 216)
        cheb = np.max(np.abs(offs), -1)
        near_code = ((offs[..., 2] + 1) * 3 + (offs[..., 1] + 1)) * 3 + (offs[..., 0] + 1)
        is_near = cheb <= 1
        tables = self._near_tables(h)
        vol = jnp.prod(h)
        sig_pad = jnp.concatenate([sig_t, jnp.zeros_like(sig_t[:1])], 0)
        nb27 = jnp.asarray(self._neighbour_index(idx, n, _NEAR[None]))
        lo = box[0]

        offs_j = jnp.asarray(offs, h.dtype)

        def fine_row(args):
            ci, sig_i, nb27_i, nb_i, off_i, code_i, near_i = args
            g27 = self._near_factors(tables, sig_i, sig_pad[nb27_i])        # (27, n_wl)
            cj = ci[None, :] + off_i * h[None, :]
            tau = self._march_tau(sig_fine, lo, 0.5 * h, 2 * n,
                                  jnp.broadcast_to(ci, cj.shape), cj, 12)
            r2 = jnp.sum((off_i * h[None, :]) ** 2, -1)
            r2 = jnp.where(r2 > 0, r2, 1.0)
            kappa = self._geometry_factor(h, off_i.astype(jnp.int32))
            g = vol / (4.0 * jnp.pi) * jnp.exp(-tau) * (kappa / r2)[:, None]
            g = g * _sinhc_cell(sig_pad[nb_i], off_i * h[None, :] / jnp.sqrt(r2)[:, None], h,
                                jnp.sqrt(r2))
            return jnp.where(near_i[:, None], g27[jnp.clip(code_i, 0, 26)], g)

        Gf = jax.lax.map(fine_row, (centres, sig_t, nb27, jnp.asarray(nb), offs_j,
                                    jnp.asarray(near_code), jnp.asarray(is_near)),
                         batch_size=64)                                    # (C, 216, n_wl)
        Gf = jnp.where(jnp.asarray(nb < C)[..., None], Gf, 0.0)
        nbj = jnp.asarray(np.minimum(nb, C - 1))
        parent_j = jnp.asarray(parent)

        def step(x):
            src = q + sig_s * x                                            # (C, w)
            near = jnp.sum(Gf * src[nbj], axis=1)
            far = jnp.einsum("wij,jw->iw", Gc_far, restrict(src))
            return near + far[parent_j]

        S, it, res = self._iterate(step, q)
        pairs = C * 216 + nc ** 6
        return dict(S_ms=S, sigma_t=sig_t, sigma_s=sig_s, q=q, iterations=it, residual=res,
                    pairs=jnp.asarray(pairs))

    # -- AbstractIntegrator ----------------------------------------------------------------
    def prepare(self, scene):
        ss_prep = self.single.prepare(scene)
        sol = self.solve(scene, ss_prep)
        n = self.cells
        grids = tuple(Grid(sol["S_ms"][:, w].reshape(n, n, n), scene.medium.bounds,
                           sigma_t=1.0, majorant_block=n)
                      for w in range(sol["S_ms"].shape[-1]))
        return dict(single=ss_prep, S_ms=grids, iterations=sol["iterations"],
                    residual=sol["residual"])

    def radiance(self, scene, origin, direction, key, prepared):
        L1 = self.single.radiance(scene, origin, direction, key, prepared["single"])
        medium = scene.medium
        t0, t1 = medium.segment(origin, direction, jnp.asarray(_BIG, origin.dtype))
        n = self.num_steps
        dt = (t1 - t0) / n
        ts = t0 + (jnp.arange(n, dtype=origin.dtype) + 0.5) * dt
        xs = origin[None, :] + ts[:, None] * direction[None, :]
        sig = jax.vmap(lambda x: scene.spectrum(medium.sigma_t(x)))(xs)
        ss = jax.vmap(lambda x: scene.spectrum(medium.sigma_s(x)))(xs)
        S = jax.vmap(lambda x: jnp.stack([g.density_at(x) for g in prepared["S_ms"]]))(xs)
        S = S * jnp.ones((1, scene.n_wavelengths), xs.dtype)
        # exponential integration within each step (sigma_t, source constant over it)
        tau_after = jnp.cumsum(sig * dt, axis=0)
        T_start = jnp.exp(-(tau_after - sig * dt))
        Lms = jnp.sum(T_start * ss * S * _one_minus_exp_over(sig, dt), axis=0)
        return L1 + Lms

    def with_cells(self, cells: int) -> VolumetricRadiosity:
        """The same settings on ``cells^3`` cells (all pairs if they fit ``max_pairs``)."""
        c2f = self.coarse_to_fine
        if c2f is True and cells % 2:
            c2f = False
        return VolumetricRadiosity(cells, self.num_steps, subsamples=self.subsamples,
                                   directions=self.directions, tol=self.tol,
                                   max_iter=self.max_iter, coarse_to_fine=c2f,
                                   max_pairs=self.max_pairs,
                                   light_cache=self.single.light_cache)

    # -- error estimate --------------------------------------------------------------------
    def error_estimate(self, scene, camera, *, spp: int = 1, order: float = 1.0):
        """Richardson estimate of the image error due to the cell discretisation.

        Renders with ``cells`` and with ``cells // 2`` (same other settings) and returns a dict:
        ``image`` (this integrator's image), ``coarse_image``, ``abs_l2 = ||I_N - I_{N/2}||_2 /
        (2^order - 1)`` and ``rel_l2 = abs_l2 / ||I_N||_2``. ``order=1`` (default): on
        nebula-shell the actual error (against a 4096-spp path-traced reference, its noise
        removed) is 0.49, 0.65 and 0.97 of this estimate at 8^3, 16^3 and 32^3 (coarse-to-fine):
        the local order falls below 1 at 32^3, so there the estimate is barely an upper bound."""
        from ..render import render

        if self.cells < 4:
            raise ValueError(f"VolumetricRadiosity.error_estimate needs cells >= 4, got "
                             f"{self.cells}.")
        if not order > 0:
            raise ValueError(f"error_estimate order={order!r} must be > 0.")
        coarse = self.with_cells(self.cells // 2)
        img = render(scene, camera, self, spp=spp)
        img_c = render(scene, camera, coarse, spp=spp)
        abs_l2 = float(np.linalg.norm(img - img_c)) / (2.0 ** order - 1.0)
        return dict(image=img, coarse_image=img_c, abs_l2=abs_l2,
                    rel_l2=abs_l2 / float(np.linalg.norm(img)))
