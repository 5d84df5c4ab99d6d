"""Volumetric photon mapping: a k-NN ray-march estimate and the beam radiance estimate.

Photon tracing (``prepare``): ``n_photons`` random walks from the scene's point and directional
lights, with spectral delta tracking against the medium's piecewise majorant (the free-flight
scheme of :class:`~pmastro.integrators.PathTracer`), exact phase sampling, and Russian roulette
from ``rr_depth`` on, capped at ``max_depth`` scattering events (static, with masking). A
photon is stored at every real scattering event ``k >= store_from`` with its position, its
propagation direction before the event and its power per wavelength.

Power convention: a photon stores ``Phi_0 * w_s``, the weight *after* the scattering choice,
which already carries the factor sigma_s / sigma_t (in a homogeneous grey medium it is exactly
``Phi_0 albedo^k`` at the k-th event). Summed over a volume V these powers estimate
``V sigma_s(x) integral L(x, w') dw'`` (the scattered power), so the in-scattered source is
``S(x, w) = sum_p p(w_p . w) Phi_p / V`` with no division by sigma_s (Jensen & Christensen
1998 store the incident power and divide by sigma_s; the two are the same estimator).

Gathering, for one camera ray (both estimators give radiance in the units of the light's
intensity per unit area, W m^-2 sr^-1 nm^-1, like every pmastro integrator):

- :class:`PhotonMapKNN`: midpoint ray marching with ``num_steps`` nodes; at each node the source
  is the k-nearest-neighbour density estimate of Jensen & Christensen 1998 ("Efficient
  simulation of light transport in scenes with participating media using photon maps",
  SIGGRAPH), in the form ``sum_{k-1 nearest} p Phi / (4/3 pi r_k^3)``: r_k is the distance of
  the k-th photon, which itself is left out (for a Poisson process (k-1)/V(r_k) is unbiased,
  Jensen's k/V(r_k) overestimates by k/(k-1): measured +4.6% at k=16). Where fewer than k
  photons lie within ``max_radius`` all of them are summed over the ``max_radius`` ball.
- :class:`PhotonMapBeam`: one query along the whole ray (Jarosz, Zwicker & Jensen 2008, "The beam
  radiance estimate for volumetric photon mapping", Computer Graphics Forum 27(2)): photons are
  spheres of radius r and ``L = sum_i K2(d_i) T(0, t_i) p(w_i . w) Phi_i`` with d_i the
  photon's distance to the ray, t_i its projection on the ray and K2 = 1/(pi r^2) the 2-D
  uniform kernel over the disc (Jarosz's eq. with sigma_s(x_i) already in Phi_i, see above).

``direct="exact"`` (default) stores photons from the second scattering event on and adds the
single-scattered radiance by deterministic quadrature
(:class:`~pmastro.integrators.SingleScattering`); this removes the bias and the blotches of the
brightest, most peaked term. ``direct="photons"`` stores every event and estimates all orders
from photons.

Acceleration (under jit, static shapes): a uniform grid of ``grid_cells``^3 cells over the
medium's bounds whose cell size is ``max(extent / grid_cells, R)`` per axis (R = ``max_radius``
for k-NN, ``2 radius`` for the beam, so a grid with too few cells only grows, never misses).
Entries are argsorted by cell index and cell ranges found by ``searchsorted``. Cells are read in
chunks of ``chunk`` entries by a while loop, so any occupancy is handled exactly (no cap, no
lost photons); ``chunk`` only trades loop trips against wasted lanes.

- k-NN: photons are stored once; a query visits the 3 x 3 x 3 cells around the point as 9
  contiguous rows of 3 cells and keeps a running k-best by ``lax.top_k``: the same neighbours
  as brute force within ``max_radius`` (tested).
- beam: each photon is inserted into every cell its sphere's bounding box overlaps (<= 8, since
  cells are >= 2 r wide) of a grid padded by r; a query walks the cells the ray crosses (3-D
  DDA) and counts a photon in the cell that holds its projection point, so each photon within
  r of the ray is counted exactly once (tested against brute force).
  ``photon_stats(scene)`` reports stored photons, total power and the largest occupancy.

Both integrators are deterministic given ``seed`` (``deterministic = True``): the photon map is
traced once per render with a fixed seed, so the noise is frozen into the image as correlated
low-frequency blotches rather than per-pixel noise; average renders with different ``seed``
values to reduce it. Bias: the kernel radius blurs the source (O(r^2) for smooth media) and
the k-NN radius estimate adds a small positive bias; both vanish as photons grow and the radius
shrinks. Gradients are not supported (photon positions are sampled).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._rng import _pcg, uniform
from ..geometry import direction_from_cos, intersect_box
from ..lights import DirectionalLight, PointLight
from ._base import AbstractIntegrator
from ._deterministic import SingleScattering
from ._path import spectral_event

_BIG = 1e30


# ----------------------------------------------------------------------------------------------
# photon tracing
class Photons(NamedTuple):
    """Stored photons, flattened over (photon, event slot); invalid slots have ``valid=False``
    and zero power."""

    position: jnp.ndarray  # (M, 3)
    direction: jnp.ndarray  # (M, 3) propagation direction before the event
    power: jnp.ndarray  # (M, n_wl) [W nm^-1]
    valid: jnp.ndarray  # (M,)
    depth: jnp.ndarray  # (M,) scattering order of the event (1 = first scattering)


class _W(NamedTuple):
    x: jnp.ndarray
    d: jnp.ndarray
    w: jnp.ndarray
    t: jnp.ndarray
    t_end: jnp.ndarray
    piece_end: jnp.ndarray
    mu: jnp.ndarray
    depth: jnp.ndarray
    alive: jnp.ndarray
    new_segment: jnp.ndarray
    i: jnp.ndarray
    pos: jnp.ndarray
    dirs: jnp.ndarray
    pw: jnp.ndarray


def _emit(scene, n_photons, seeds, dtype):
    """Origins, directions and powers (per photon, per wavelength) of the emitted photons.

    Photon j belongs to light ``j % n_lights``; a light's power is split equally over its
    photons: point light 4 pi I / N_l (isotropic), directional light E pi R^2 / N_l over a disc
    of radius R (the bounds' half diagonal) facing the sun.
    """
    lights = scene.delta_lights
    nl = len(lights)
    idx = np.arange(n_photons) % nl
    counts = np.bincount(idx, minlength=nl)
    u1 = uniform(seeds, jnp.uint32(1 << 30), dtype)
    u2 = uniform(seeds, jnp.uint32((1 << 30) + 1), dtype)
    n = scene.n_wavelengths
    box = scene.medium.bounds.astype(dtype)
    centre = 0.5 * (box[0] + box[1])
    R = 0.5 * jnp.linalg.norm(box[1] - box[0]) * 1.001
    origins, dirs, powers = [], [], []
    for li, light in enumerate(lights):
        if isinstance(light, PointLight):
            z = 1.0 - 2.0 * u1
            s = jnp.sqrt(jnp.clip(1.0 - z * z, 0.0, 1.0))
            phi = 2.0 * jnp.pi * u2
            d = jnp.stack([s * jnp.cos(phi), s * jnp.sin(phi), z], -1)
            o = jnp.broadcast_to(light.position.astype(dtype)[None, :], d.shape)
            P = 4.0 * jnp.pi * scene.spectrum(light.intensity.astype(dtype)) / counts[li]
        else:  # DirectionalLight (check() admits nothing else)
            ax = light.to_sun.astype(dtype)
            rr = R * jnp.sqrt(u1)
            phi = 2.0 * jnp.pi * u2
            d0 = -ax
            pts = jax.vmap(lambda c, f, ax=ax: direction_from_cos(ax, c, f))(
                jnp.zeros_like(rr), phi)  # unit vectors perpendicular to the beam
            o = centre[None, :] + 2.0 * R * ax[None, :] + rr[:, None] * pts
            d = jnp.broadcast_to(d0[None, :], o.shape)
            P = scene.spectrum(light.irradiance.astype(dtype)) * jnp.pi * R * R / counts[li]
        origins.append(o)
        dirs.append(d)
        powers.append(jnp.broadcast_to(P[None, :], (n_photons, n)))
    sel = jnp.asarray(idx)
    o = jnp.stack(origins)[sel, jnp.arange(n_photons)]
    d = jnp.stack(dirs)[sel, jnp.arange(n_photons)]
    P = jnp.stack(powers)[sel, jnp.arange(n_photons)]
    return o, d, P


def _walk(scene, x0, d0, seed, *, max_depth, store_from, rr_depth, max_events):
    """One photon's random walk; returns the event slots (pos, dir, weight) [max_depth]."""
    medium = scene.medium
    dtype = x0.dtype
    n = scene.n_wavelengths
    slots = max_depth

    def u(s, k):
        return uniform(seed, s.i * jnp.uint32(8) + jnp.uint32(k), dtype)

    def start_segment(s):
        t0, t1 = medium.segment(s.x, s.d, jnp.asarray(_BIG, dtype))
        maj, _, tn = medium.majorant_at(s.x, s.d, t0, t1)
        mu = jax.lax.stop_gradient(jnp.max(scene.spectrum(maj)))
        return s._replace(t=t0, t_end=t1, piece_end=jnp.minimum(tn, t1), mu=mu,
                          new_segment=jnp.array(False), alive=s.alive & (t1 > t0))

    def body(s):
        s = jax.tree_util.tree_map(lambda a, b: jnp.where(s.new_segment, a, b),
                                   start_segment(s), s)
        has_mu = s.mu > 0
        mu_safe = jnp.where(has_mu, s.mu, 1.0)
        t_c = jnp.where(has_mu, s.t - jnp.log(u(s, 0)) / mu_safe, jnp.inf)
        crosses = t_c >= s.piece_end
        escaped = crosses & (s.piece_end >= s.t_end)
        maj, _, tn = medium.majorant_at(s.x, s.d, s.piece_end, s.t_end)
        crossed = s._replace(t=s.piece_end, piece_end=jnp.minimum(tn, s.t_end),
                             mu=jax.lax.stop_gradient(jnp.max(scene.spectrum(maj))),
                             alive=s.alive & ~escaped)
        xc = s.x + jnp.where(crosses, s.t, t_c) * s.d
        sig_t = scene.spectrum(medium.sigma_t(xc))
        sig_s = scene.spectrum(medium.sigma_s(xc))
        sig_n = jnp.maximum(s.mu - sig_t, 0.0)
        p_s, w_s, w_n, tot = spectral_event(s.w, sig_s, sig_n, mu_safe)
        scatter = u(s, 1) < p_s
        dead = tot <= 0
        nulled = s._replace(t=t_c, w=w_n, alive=s.alive & ~dead)
        depth = s.depth + 1
        slot = jnp.clip(depth - 1, 0, slots - 1)
        store = depth >= store_from
        pos = s.pos.at[slot].set(jnp.where(store, xc, s.pos[slot]))
        dirs = s.dirs.at[slot].set(jnp.where(store, s.d, s.dirs[slot]))
        pw = s.pw.at[slot].set(jnp.where(store, w_s, s.pw[slot]))
        ph = medium.phase_at(xc)
        mu_cos = ph.sample_cos_theta(u(s, 2))
        new_d = direction_from_cos(s.d, mu_cos, 2 * jnp.pi * u(s, 3))
        w_new = w_s * scene.spectrum(jnp.asarray(ph.eval(mu_cos))) / ph.pdf(mu_cos)
        q = jnp.clip(jnp.max(jnp.abs(w_new)), 0.05, 0.95)
        rr = depth >= rr_depth
        survive = jnp.where(rr, u(s, 4) < q, True)
        w_new = jnp.where(rr, w_new / q, w_new)
        scattered = s._replace(x=xc, d=new_d, w=w_new, depth=depth, pos=pos, dirs=dirs, pw=pw,
                               alive=s.alive & survive & ~dead & (depth < max_depth),
                               new_segment=jnp.array(True))
        collided = jax.tree_util.tree_map(lambda a, b: jnp.where(scatter, a, b), scattered,
                                          nulled)
        out = jax.tree_util.tree_map(lambda c, k: jnp.where(crosses, c, k), crossed, collided)
        return out._replace(i=s.i + jnp.uint32(1))

    init = _W(x=x0, d=d0, w=jnp.ones((n,), dtype), t=jnp.zeros((), dtype),
              t_end=jnp.zeros((), dtype), piece_end=jnp.zeros((), dtype),
              mu=jnp.zeros((), dtype), depth=jnp.int32(0), alive=jnp.array(True),
              new_segment=jnp.array(True), i=jnp.uint32(0),
              pos=jnp.zeros((slots, 3), dtype), dirs=jnp.zeros((slots, 3), dtype),
              pw=jnp.zeros((slots, n), dtype))
    out = jax.lax.while_loop(lambda s: s.alive & (s.i < max_events), body, init)
    filled = (jnp.arange(slots) < out.depth) & (jnp.arange(slots) + 1 >= store_from)
    return out.pos, out.dirs, out.pw, filled


def trace_photons(scene, n_photons: int, seed, *, max_depth: int = 32, store_from: int = 1,
                  rr_depth: int = 3, max_events: int = 4096, dtype=None) -> Photons:
    """Trace the photon map (traceable; see the module docstring). ``seed``: an integer (or a
    uint32 array) that fixes every random number."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    base = _pcg(jnp.asarray(seed, jnp.uint32) + jnp.uint32(0x68E31DA4))
    seeds = _pcg(base ^ _pcg(jnp.arange(n_photons, dtype=jnp.uint32) * jnp.uint32(2654435761)))
    o, d, P = _emit(scene, n_photons, seeds, dtype)

    def one(x0, d0, sd):
        return _walk(scene, x0, d0, sd, max_depth=max_depth, store_from=store_from,
                     rr_depth=rr_depth, max_events=max_events)

    pos, dirs, pw, filled = jax.vmap(one)(o, d, seeds)
    power = jnp.where(filled[..., None], pw * P[:, None, :], 0.0)
    depth = jnp.broadcast_to(jnp.arange(1, max_depth + 1)[None, :], filled.shape)
    M = n_photons * max_depth
    return Photons(pos.reshape(M, 3), dirs.reshape(M, 3), power.reshape(M, -1),
                   filled.reshape(M), depth.reshape(M))


# ----------------------------------------------------------------------------------------------
# uniform grid
class PhotonGrid(NamedTuple):
    lo: jnp.ndarray  # (3,) grid origin
    h: jnp.ndarray  # (3,) cell size
    start: jnp.ndarray  # (n_cells + 1,) entry range of each cell in the sorted order
    entry: jnp.ndarray  # (E,) photon index of each sorted entry
    n: int  # cells per axis (static python int)


def _cell_size(lo, hi, cells, min_size):
    return jnp.maximum((hi - lo) / cells, min_size)


def _flat(c, n):
    return (c[..., 2] * n + c[..., 1]) * n + c[..., 0]


def build_grid(points, valid, lo, hi, cells: int, min_size, inflate):
    """Sort ``points`` (M, 3) into a ``cells``^3 uniform grid from ``lo`` with cell size
    ``max((hi - lo)/cells, min_size)``. ``inflate`` = 0: one entry per point; ``inflate = r``
    (with min_size >= 2 r): each point goes into every cell its r-ball's bounding box overlaps."""
    h = _cell_size(lo, hi, cells, min_size)
    M = points.shape[0]
    n_cells = cells**3

    def cell_of(x):
        return jnp.clip(jnp.floor((x - lo[None, :]) / h[None, :]).astype(jnp.int32), 0,
                        cells - 1)

    if inflate is None:
        keys = jnp.where(valid, _flat(cell_of(points), cells), n_cells)
        ids = jnp.arange(M, dtype=jnp.int32)
    else:
        a = cell_of(points - inflate)
        b = cell_of(points + inflate)
        corners = []
        oks = []
        for k in range(8):
            off = jnp.array([(k >> j) & 1 for j in range(3)], jnp.int32)
            c = a + off[None, :] * (b - a)
            # a corner repeating another (an axis with a == b) is dropped
            ok = jnp.all((off[None, :] == 0) | (b > a), axis=-1)
            corners.append(_flat(c, cells))
            oks.append(ok & valid)
        keys = jnp.where(jnp.stack(oks, 1), jnp.stack(corners, 1), n_cells).reshape(-1)
        ids = jnp.repeat(jnp.arange(M, dtype=jnp.int32), 8)
    order = jnp.argsort(keys)
    sk = keys[order]
    start = jnp.searchsorted(sk, jnp.arange(n_cells + 1, dtype=sk.dtype), side="left")
    return PhotonGrid(lo, h, start.astype(jnp.int32), ids[order], cells)


# ----------------------------------------------------------------------------------------------
# integrators
_DIRECT = ("exact", "photons")


def _check_int(owner, name, v, lo):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise ValueError(f"{owner}.{name}={v!r} must be an integer >= {lo}.")
    return int(v)


def _check_pos(owner, name, v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name}={v!r} must be a positive finite number.") from None
    if not np.isfinite(f) or f <= 0:
        raise ValueError(f"{owner}.{name}={v!r} must be a positive finite number.")
    return f


class _Common:
    """Checks and photon tracing shared by the two estimators (a mixin of plain methods)."""

    def _check_scene(self, scene):
        name = type(self).__name__
        m = scene.medium
        if m is None or not m.scatters:
            raise TypeError(f"{name} needs a scattering medium in the scene.")
        if m.emits:
            raise TypeError(f"{name} does not transport emission (photons come from lights "
                            "only); use PathTracer for emitting media.")
        if scene.surface is not None:
            raise TypeError(f"{name} does not handle surfaces; use PathTracer.")
        if scene.environment is not None:
            raise TypeError(f"{name} does not emit photons from an environment light; use "
                            "PathTracer.")
        lights = scene.delta_lights
        if not lights or not all(isinstance(li, (PointLight, DirectionalLight))
                                 for li in lights):
            raise TypeError(f"{name} needs point or directional lights, got "
                            f"{[type(li).__name__ for li in scene.lights]}.")
        b = np.asarray(m.bounds)
        if not np.all(np.isfinite(b)):
            raise TypeError(f"{name} needs a medium with finite bounds (the photon grid covers "
                            f"them), got {b.tolist()}.")

    def _photons(self, scene):
        dtype = scene.medium.bounds.dtype
        return trace_photons(scene, self.n_photons, self.seed, max_depth=self.max_depth,
                             store_from=2 if self.direct == "exact" else 1,
                             rr_depth=self.rr_depth, max_events=self.max_events, dtype=dtype)

    def _single(self):
        return SingleScattering(self.ss_steps, light_cache=self.light_cache)

    def _prepare_common(self, scene):
        ph = self._photons(scene)
        ss = self._single().prepare(scene) if self.direct == "exact" else None
        return ph, ss

    def _add_single(self, scene, origin, direction, key, ss_prep, L):
        if self.direct == "exact":
            L = L + self._single().radiance(scene, origin, direction, key, ss_prep)
        return L


def _init_common(self, owner, n_photons, max_depth, rr_depth, max_events, direct, seed,
                 grid_cells, chunk, ss_steps, light_cache):
    self.n_photons = _check_int(owner, "n_photons", n_photons, 1)
    self.max_depth = _check_int(owner, "max_depth", max_depth, 1)
    self.rr_depth = _check_int(owner, "rr_depth", rr_depth, 1)
    self.max_events = _check_int(owner, "max_events", max_events, 1)
    if direct not in _DIRECT:
        raise ValueError(f"{owner}.direct={direct!r}; allowed: 'exact', 'photons'.")
    if direct == "exact" and max_depth < 2:
        raise ValueError(f"{owner}.max_depth={max_depth} with direct='exact' stores nothing "
                         "(photons are stored from the 2nd event on); use max_depth >= 2.")
    self.direct = direct
    # an array leaf: a new seed does not recompile
    self.seed = jnp.asarray(_check_int(owner, "seed", seed, 0) % 2**32, jnp.uint32)
    self.grid_cells = _check_int(owner, "grid_cells", grid_cells, 1)
    self.chunk = _check_int(owner, "chunk", chunk, 1)
    self.ss_steps = _check_int(owner, "ss_steps", ss_steps, 1)
    self.light_cache = SingleScattering(1, light_cache=light_cache).light_cache


class PhotonMapKNN(_Common, AbstractIntegrator):
    """Volumetric photon map, gathered by ray marching with k-nearest-neighbour density
    estimates (Jensen & Christensen 1998). See the module docstring for the physics, units,
    the acceleration grid and the bias.

    Time/error knobs: ``n_photons`` (tracing time and memory ~ linear; noise ~ 1/sqrt), ``k``
    (larger: smoother, more blur bias), ``num_steps`` (march nodes per ray: gather time ~
    linear), ``max_radius`` (search radius cap and grid cell size; must exceed the typical k-th
    neighbour distance, else the estimate falls back to the max_radius ball: more noise;
    larger: more candidates per query), ``chunk`` (entries per loop trip: speed only, exact
    for any value). ``direct``: 'exact' (single scattering by quadrature
    with ``ss_steps`` nodes and ``light_cache``) or 'photons'.
    """

    n_photons: int = eqx.field(static=True)
    k: int = eqx.field(static=True)
    max_radius: float = eqx.field(static=True)
    num_steps: int = eqx.field(static=True)
    max_depth: int = eqx.field(static=True)
    rr_depth: int = eqx.field(static=True)
    max_events: int = eqx.field(static=True)
    direct: str = eqx.field(static=True)
    seed: jnp.ndarray
    grid_cells: int = eqx.field(static=True)
    chunk: int = eqx.field(static=True)
    ss_steps: int = eqx.field(static=True)
    light_cache: int | str | None = eqx.field(static=True)
    deterministic = True

    def __init__(self, n_photons: int = 65536, k: int = 32, *, max_radius: float = 0.1,
                 num_steps: int = 64, max_depth: int = 32, rr_depth: int = 3,
                 max_events: int = 4096, direct: str = "exact", seed: int = 0,
                 grid_cells: int = 64, chunk: int = 128, ss_steps: int = 128,
                 light_cache: int | str | None = "auto"):
        owner = "PhotonMapKNN"
        _init_common(self, owner, n_photons, max_depth, rr_depth, max_events, direct, seed,
                     grid_cells, chunk, ss_steps, light_cache)
        self.k = _check_int(owner, "k", k, 2)
        self.max_radius = _check_pos(owner, "max_radius", max_radius)
        self.num_steps = _check_int(owner, "num_steps", num_steps, 1)

    def check(self, scene):
        self._check_scene(scene)

    def prepare(self, scene):
        ph, ss = self._prepare_common(scene)
        box = scene.medium.bounds.astype(ph.position.dtype)
        grid = build_grid(ph.position, ph.valid, box[0], box[1], self.grid_cells,
                          jnp.asarray(self.max_radius, box.dtype), None)
        # photons in sorted order (one entry each): contiguous reads in the query
        e = grid.entry
        return (ph._replace(position=ph.position[e], direction=ph.direction[e],
                            power=ph.power[e], valid=ph.valid[e], depth=ph.depth[e]),
                grid, ss)

    def _neighbours(self, photons, grid, x):
        """Indices (k,) and squared distances (k,) of the k nearest photons within max_radius
        (index -1 / distance inf where fewer were found): exact, any cell occupancy."""
        n = grid.n
        C = self.chunk
        k = self.k
        c = jnp.clip(jnp.floor((x - grid.lo) / grid.h).astype(jnp.int32), 0, n - 1)
        dz, dy = jnp.meshgrid(jnp.arange(-1, 2), jnp.arange(-1, 2), indexing="ij")
        zz = c[2] + dz.ravel()
        yy = c[1] + dy.ravel()
        row_ok = (zz >= 0) & (zz < n) & (yy >= 0) & (yy < n)
        base = (jnp.clip(zz, 0, n - 1) * n + jnp.clip(yy, 0, n - 1)) * n
        a = grid.start[base + jnp.maximum(c[0] - 1, 0)]
        b = grid.start[base + jnp.minimum(c[0] + 1, n - 1) + 1]
        cnt = jnp.where(row_ok, b - a, 0)
        cum = jnp.concatenate([jnp.zeros((1,), cnt.dtype), jnp.cumsum(cnt)])
        total = cum[-1]
        r2max = jnp.asarray(self.max_radius**2, x.dtype)
        ar = jnp.arange(C, dtype=cum.dtype)

        def body(state):
            j, best_i, best_d = state
            v = j * C + ar  # virtual index into the 9 concatenated rows
            row = jnp.clip(jnp.searchsorted(cum, v, side="right") - 1, 0, 8)
            e = a[row] + v - cum[row]
            ok = v < total
            e = jnp.where(ok, e, 0)
            d2 = jnp.sum((photons.position[e] - x[None, :]) ** 2, axis=-1)
            d2 = jnp.where(ok & (d2 <= r2max), d2, jnp.inf)
            all_d = jnp.concatenate([best_d, d2])
            all_i = jnp.concatenate([best_i, e])
            neg, sel = jax.lax.top_k(-all_d, k)
            return j + 1, all_i[sel], -neg

        init = (jnp.zeros((), cum.dtype), jnp.full((k,), -1, jnp.int32),
                jnp.full((k,), jnp.inf, x.dtype))
        _, idx, d2 = jax.lax.while_loop(lambda s: s[0] * C < total, body, init)
        return jnp.where(jnp.isfinite(d2), idx, -1), d2

    def radiance(self, scene, origin, direction, key, prepared):
        photons, grid, ss = prepared
        medium = scene.medium
        dtype = origin.dtype
        t0, t1 = medium.segment(origin, direction, jnp.asarray(_BIG, dtype))
        dt = (t1 - t0) / self.num_steps
        ts = t0 + (jnp.arange(self.num_steps, dtype=dtype) + 0.5) * dt
        xs = origin[None, :] + ts[:, None] * direction[None, :]
        sig = jax.vmap(lambda x: scene.spectrum(medium.sigma_t(x)))(xs)
        tau = jnp.cumsum(sig * dt, axis=0) - 0.5 * sig * dt  # to each node's midpoint
        r2max = jnp.asarray(self.max_radius**2, dtype)

        def source(x):
            idx, d2 = self._neighbours(photons, grid, x)
            found = idx >= 0
            full = jnp.all(found)
            # k found: the k-1 inside the k-th distance over its ball ((k-1)/V(r_k) is
            # unbiased for a Poisson process; Jensen's k/V(r_k) is biased by k/(k-1));
            # fewer: all of them over the max_radius ball
            r2 = jnp.where(full, d2[-1], r2max)
            found = found & ~(full & (jnp.arange(self.k) == self.k - 1))
            r2 = jnp.where(r2 > 0, r2, r2max)
            ii = jnp.maximum(idx, 0)
            cos = -(photons.direction[ii] @ direction)
            ph = medium.phase_at(x)
            pv = jax.vmap(lambda c: scene.spectrum(jnp.asarray(ph.eval(c))))(cos)
            s = jnp.sum(jnp.where(found[:, None], pv * photons.power[ii], 0.0), axis=0)
            return s / (4.0 / 3.0 * jnp.pi * r2 ** 1.5)

        S = jax.vmap(source)(xs)
        L = jnp.sum(jnp.exp(-tau) * S, axis=0) * dt
        return self._add_single(scene, origin, direction, key, ss, L)

    def photon_stats(self, scene) -> dict:
        """Eager diagnostics: stored photons, total stored power per wavelength, and the
        largest 3-cell row occupancy (a query reads its 9 rows in ceil(total / chunk) steps)."""
        self.check(scene)
        photons, grid, _ = eqx.filter_jit(type(self).prepare)(self, scene)
        counts = np.diff(np.asarray(grid.start))
        n = grid.n
        pad = np.pad(counts.reshape(n, n, n), ((0, 0), (0, 0), (1, 1)))
        rows = pad[:, :, :-2] + pad[:, :, 1:-1] + pad[:, :, 2:]
        return dict(stored=int(np.sum(np.asarray(photons.valid))),
                    power=np.asarray(photons.power).sum(0), max_row=int(rows.max()))


class PhotonMapBeam(_Common, AbstractIntegrator):
    """Volumetric photon map gathered by the beam radiance estimate (Jarosz, Zwicker & Jensen
    2008): one query along the whole camera ray, photons as spheres of ``radius`` [m] with the
    2-D uniform kernel 1/(pi r^2). See the module docstring for physics, units and the grid.

    Camera-ray transmittance to each photon's projection point is interpolated from the
    cumulative optical depth on ``num_steps`` midpoint nodes (closed form when the medium has
    one). Time/error knobs: ``n_photons``, ``radius`` (blur bias ~ r^2 against noise
    ~ 1/(r sqrt(n_photons))), ``chunk`` (entries per loop trip: speed only, exact for any
    value), ``grid_cells`` (cells are ``max(extent / grid_cells, 2 radius)`` wide: keep
    extent/grid_cells <= 2 radius), ``num_steps``, ``ss_steps`` / ``light_cache`` (the exact
    single-scattering part, ``direct='exact'``).
    """

    n_photons: int = eqx.field(static=True)
    radius: float = eqx.field(static=True)
    num_steps: int = eqx.field(static=True)
    max_depth: int = eqx.field(static=True)
    rr_depth: int = eqx.field(static=True)
    max_events: int = eqx.field(static=True)
    direct: str = eqx.field(static=True)
    seed: jnp.ndarray
    grid_cells: int = eqx.field(static=True)
    chunk: int = eqx.field(static=True)
    ss_steps: int = eqx.field(static=True)
    light_cache: int | str | None = eqx.field(static=True)
    deterministic = True

    def __init__(self, n_photons: int = 65536, radius: float = 0.05, *, num_steps: int = 128,
                 max_depth: int = 32, rr_depth: int = 3, max_events: int = 4096,
                 direct: str = "exact", seed: int = 0, grid_cells: int = 64,
                 chunk: int = 128, ss_steps: int = 128,
                 light_cache: int | str | None = "auto"):
        owner = "PhotonMapBeam"
        _init_common(self, owner, n_photons, max_depth, rr_depth, max_events, direct, seed,
                     grid_cells, chunk, ss_steps, light_cache)
        self.radius = _check_pos(owner, "radius", radius)
        self.num_steps = _check_int(owner, "num_steps", num_steps, 1)

    def check(self, scene):
        self._check_scene(scene)

    def prepare(self, scene):
        ph, ss = self._prepare_common(scene)
        box = scene.medium.bounds.astype(ph.position.dtype)
        r = jnp.asarray(self.radius, box.dtype)
        # pad by r: every point within r of a photon lies inside the grid
        grid = build_grid(ph.position, ph.valid, box[0] - r, box[1] + r, self.grid_cells,
                          2.0 * r, r)
        return ph, grid, ss

    def _tau(self, scene, origin, direction, t0, t1):
        medium = scene.medium
        dtype = origin.dtype
        n = self.num_steps
        edges = t0 + (t1 - t0) * jnp.arange(n + 1, dtype=dtype) / n
        if medium.has_exact_optical_depth:
            return edges, lambda t: scene.spectrum(medium.optical_depth(origin, direction, t0,
                                                                        t))
        mids = 0.5 * (edges[1:] + edges[:-1])
        sig = jax.vmap(lambda t: scene.spectrum(medium.sigma_t(origin + t * direction)))(mids)
        cum = jnp.concatenate([jnp.zeros((1, sig.shape[1]), dtype),
                               jnp.cumsum(sig * ((t1 - t0) / n), axis=0)], 0)

        def tau_at(t):
            return jax.vmap(lambda c: jnp.interp(t, edges, c), in_axes=1)(cum)

        return edges, tau_at

    def radiance(self, scene, origin, direction, key, prepared):
        photons, grid, ss = prepared
        medium = scene.medium
        dtype = origin.dtype
        nwl = scene.n_wavelengths
        r = jnp.asarray(self.radius, dtype)
        t0, t1 = medium.segment(origin, direction, jnp.asarray(_BIG, dtype))
        _, tau_at = self._tau(scene, origin, direction, t0, t1)
        # 3-D DDA over the cells the ray crosses
        n = grid.n
        lo, h = grid.lo, grid.h
        hi = lo + n * h
        # the padded grid holds every point within r of a photon: walk all of it
        ta, tb = intersect_box(origin, direction, lo, hi)
        safe = jnp.where(jnp.abs(direction) > 1e-30, direction, 1.0)
        inv = jnp.where(jnp.abs(direction) > 1e-30, 1.0 / safe, jnp.inf)
        step = jnp.where(direction >= 0, 1, -1).astype(jnp.int32)
        p = origin + ta * direction
        c = jnp.clip(jnp.floor((p - lo) / h).astype(jnp.int32), 0, n - 1)
        nxt = lo + (c + (direction >= 0).astype(jnp.int32)).astype(dtype) * h
        tmax = jnp.where(jnp.isfinite(inv), (nxt - origin) * inv, jnp.inf)
        tdelta = jnp.abs(h * inv)
        C = self.chunk
        ar = jnp.arange(C, dtype=jnp.int32)

        def body(state):
            c, tmax, t_in, off, L, it = state
            t_out = jnp.minimum(jnp.min(tmax), tb)
            cell = (c[2] * n + c[1]) * n + c[0]
            a = grid.start[cell] + off
            b = grid.start[cell + 1]
            e = a + ar
            ok = e < b
            pid = grid.entry[jnp.where(ok, e, 0)]
            xp = photons.position[pid]
            rel = xp - origin[None, :]
            tp = rel @ direction
            # squared distance to the ray from the perpendicular part (|rel|^2 - tp^2 cancels:
            # in float32, from 3 units away, it was off by ~6e-4 of r^2 for r = 0.07)
            perp = rel - tp[:, None] * direction[None, :]
            d2 = jnp.sum(perp * perp, axis=-1)
            # counted only in the cell that holds its projection point: exactly once
            ok = ok & (d2 < r * r) & (tp >= t_in) & (tp < t_out) & (tp >= 0)
            cos = -(photons.direction[pid] @ direction)
            tau = jax.vmap(tau_at)(jnp.clip(tp, t0, t1))
            pv = jax.vmap(lambda x, cc: scene.spectrum(jnp.asarray(
                medium.phase_at(x).eval(cc))))(xp, cos)
            contrib = pv * photons.power[pid] * jnp.exp(-tau)
            L = L + jnp.sum(jnp.where(ok[:, None], contrib, 0.0), axis=0)
            more = a + C < b  # this cell has more entries: read the next chunk
            ax = jnp.argmin(tmax)
            c_n = c.at[ax].add(step[ax])
            tmax_n = tmax.at[ax].add(tdelta[ax])
            return (jnp.where(more, c, c_n), jnp.where(more, tmax, tmax_n),
                    jnp.where(more, t_in, t_out), jnp.where(more, off + C, 0), L, it + 1)

        def cond(state):
            c, tmax, t_in, off, L, it = state
            inside = jnp.all((c >= 0) & (c < n))
            return inside & (t_in < tb) & (it < max_iter)

        max_iter = 3 * n + photons.position.shape[0] * 8 // C + 1
        init = (c, tmax, ta, jnp.int32(0), jnp.zeros((nwl,), dtype), jnp.int32(0))
        L = jax.lax.while_loop(cond, body, init)[4] / (jnp.pi * r * r)
        return self._add_single(scene, origin, direction, key, ss, L)

    def photon_stats(self, scene) -> dict:
        """Eager diagnostics: stored photons (slots with a photon), total stored power per
        wavelength, grid entries (<= 8 per photon) and the largest cell occupancy (a query
        reads a crossed cell in ceil(occupancy / chunk) steps)."""
        self.check(scene)
        photons, grid, _ = eqx.filter_jit(type(self).prepare)(self, scene)
        counts = np.diff(np.asarray(grid.start))
        return dict(stored=int(np.sum(np.asarray(photons.valid))),
                    power=np.asarray(photons.power).sum(0), entries=int(counts.sum()),
                    max_cell=int(counts.max()))
