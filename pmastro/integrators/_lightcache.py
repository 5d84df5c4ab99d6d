"""Shadow optical depth on the light cache's lattice from one bundle of rays: a point light
inside the box (:func:`point_light_tau`) and a directional one (:func:`directional_light_tau`).

Marching a shadow ray from each of the (R + 1)^3 corners to the light costs (R + 1)^3 x n
samples (n ~ 2R to resolve the lattice: ~R^4), although the rays to corners in nearby
directions from the light run side by side. Here the rays are shared (a cube map around the
light, as in shadow mapping): for each axis a, the rays from the light along
``e_a + u e_b + v e_c`` (u, v in [-1, 1], ``m + 1`` values each, default m = R) are followed
across the lattice's planes ``x_a = q_i``; the optical depth between successive planes is
integrated by two-point Gauss-Legendre and summed outward from the light on each side. A corner
whose largest offset from the light is along axis a lies on one of those planes, inside the
pyramid that axis's rays cover; its optical depth is interpolated bilinearly in (u, v) on that
plane. Samples: 3 (R + 1) (m + 1)^2 x 2 ~ 6 R^3, and one interpolation per corner (nothing is
carried from plane to plane, so interpolation errors do not pile up along the rays).

What is interpolated is ``tau / l``, ``l = |e_a + u e_b + v e_c|``: the optical depth per unit
of distance along the axis, the same in every direction in a homogeneous medium, so the cache's
corners are exact there. A ray that leaves the box through a side before it reaches a plane
samples the medium continued from the box's faces (positions clamped to the box): the corner's
own ray stays inside (the box is convex and the light inside it), and its neighbours stay
smooth to interpolate between (cutting them at the faces put kinks at the pyramids' edges).

Only for a light strictly inside the box: from outside, the rays' entries into the box would put
kinks between the bundle's directions; ``SingleScattering.prepare`` marches each corner then.

A directional light's rays are parallel: they cross the planes of one axis (the one they cross
fastest), are cut where they leave the box toward the sun and continued from the faces on the
other side, and each corner interpolates between the rays on its plane (~8 R^3 samples). Where
neighbouring rays leave the box through different faces (beside the box's edges, seen from the
sun) that interpolation is first order, as the cache's own lookup between corners is there;
measured on nebula-shell under two suns its lookups err 1.27-1.38x the marched cache's at equal
R, and at R = 48 (~9e5 samples) less than the marched cache at R = 32 (33^3 x 128 = 4.6e6):
``benchmarks/scripts/light_cache_bundle_error.py``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_GL = 0.5 / np.sqrt(3.0)  # two-point Gauss-Legendre nodes on [-1/2, 1/2] (weights 1/2 each)


def _lattice(medium, r):
    """``(lo, hi, q)``: the medium's box and its lattice's plane coordinates q (R + 1, 3)."""
    box = medium.bounds
    lo, hi = box[0], box[1]
    q = lo[None, :] + (jnp.arange(r + 1, dtype=box.dtype) / r)[:, None] * (hi - lo)[None, :]
    return lo, hi, q


def _bilinear(tab, i, gu, gv, m):
    """``tab[i]`` (planes x (m + 1) x (m + 1) x n_wl) interpolated bilinearly at the grid
    coordinates ``(gu, gv)`` in [0, m], per row of ``i``."""
    ju = jnp.minimum(jnp.floor(gu), m - 1).astype(jnp.int32)
    jv = jnp.minimum(jnp.floor(gv), m - 1).astype(jnp.int32)
    fu, fv = (gu - ju)[:, None], (gv - jv)[:, None]
    return ((1 - fu) * (1 - fv) * tab[i, ju, jv] + fu * (1 - fv) * tab[i, ju + 1, jv]
            + (1 - fu) * fv * tab[i, ju, jv + 1] + fu * fv * tab[i, ju + 1, jv + 1])


def point_light_tau(medium, position, r: int, m: int | None = None):
    """Optical depth from ``position`` (strictly inside ``medium.bounds``) to each of the
    (R + 1)^3 corners of the R^3 cells over ``medium.bounds``, shape
    (R + 1, R + 1, R + 1, n_wavelengths), indexed [z, y, x]; ``m`` directions per side of
    each cube-map face (default R: with the light at the box's centre the rays then cross the
    farthest planes one lattice spacing apart)."""
    m = int(r) if m is None else int(m)
    lo, hi, q = _lattice(medium, r)
    dt = q.dtype
    pos = jnp.asarray(position, dt)
    uu = -1.0 + 2.0 * jnp.arange(m + 1, dtype=dt) / m
    sig = jax.vmap(jax.vmap(lambda x: medium.sigma_t(jnp.clip(x, lo, hi))))
    planes = []
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        d = q[:, a] - pos[a]  # signed distance of each plane from the light along the axis
        plus, minus = d > 0, d < 0
        d_prev = jnp.concatenate([d[:1], d[:-1]])
        d_next = jnp.concatenate([d[1:], d[-1:]])
        # each plane's segment reaches back to the previous plane toward the light, or to the
        # light itself for the nearest one (a plane through the light: no segment)
        d_from = jnp.where(plus, jnp.maximum(d_prev, 0.0),
                           jnp.where(minus, jnp.minimum(d_next, 0.0), d))
        dirs = jnp.zeros((m + 1, m + 1, 3), dt)
        dirs = dirs.at[..., a].set(1.0).at[..., b].set(
            jnp.broadcast_to(uu[:, None], (m + 1, m + 1))).at[..., c].set(
            jnp.broadcast_to(uu[None, :], (m + 1, m + 1)))

        def segment(inp, dirs=dirs):
            d1, d0 = inp
            mid, w = 0.5 * (d0 + d1), d1 - d0
            s = sig(pos[None, None, :] + (mid - _GL * w) * dirs) + sig(
                pos[None, None, :] + (mid + _GL * w) * dirs)
            return (0.5 * jnp.abs(w)) * s  # optical depth / l of the segment, (m+1, m+1, n_wl)

        seg = jax.lax.map(segment, (d, d_from))  # (R+1, m+1, m+1, n_wl)
        pl, mi = plus[:, None, None, None], minus[:, None, None, None]
        up = jnp.cumsum(jnp.where(pl, seg, 0.0), axis=0)
        dn = jnp.flip(jnp.cumsum(jnp.flip(jnp.where(mi, seg, 0.0), 0), axis=0), 0)
        planes.append(jnp.where(pl, up, dn))

    # the corners, one lattice plane z = const at a time: each looks up the face of its
    # largest offset from the light (one bilinear lookup in the three faces' planes, stacked)
    idx = jnp.arange(r + 1)
    iy, ix = jnp.meshgrid(idx, idx, indexing="ij")
    n_wl = planes[0].shape[-1]
    tabs = jnp.concatenate(planes, axis=0)  # (3 (R+1), m+1, m+1, n_wl): face a at a (R + 1)
    others = jnp.array([[1, 2], [0, 2], [0, 1]])  # the two axes across each face, in order

    def row(iz):
        lat = jnp.stack([ix.ravel(), iy.ravel(), jnp.full(ix.size, iz)], -1)  # x fastest
        delta = q[lat, jnp.arange(3)[None, :]] - pos[None, :]
        axis = jnp.argmax(jnp.abs(delta), axis=1)  # ties: the first axis
        da = jnp.take_along_axis(delta, axis[:, None], axis=1)[:, 0]
        dbc = jnp.take_along_axis(delta, others[axis], axis=1)
        da_safe = jnp.where(da == 0.0, 1.0, da)
        u, v = dbc[:, 0] / da_safe, dbc[:, 1] / da_safe
        gu = jnp.clip((u + 1.0) * (0.5 * m), 0.0, m)
        gv = jnp.clip((v + 1.0) * (0.5 * m), 0.0, m)
        i = axis * (r + 1) + jnp.take_along_axis(lat, axis[:, None], axis=1)[:, 0]
        val = _bilinear(tabs, i, gu, gv, m)
        ell = jnp.sqrt(1.0 + u * u + v * v)[:, None]
        return jnp.where((da != 0.0)[:, None], ell * val, 0.0)

    return jax.lax.map(row, idx).reshape(r + 1, r + 1, r + 1, n_wl)


def directional_light_tau(medium, to_sun, r: int, n: int | None = None):
    """Optical depth toward a distant sun (unit ``to_sun``) from each of the (R + 1)^3 corners
    of the R^3 cells over ``medium.bounds``, shape (R + 1, R + 1, R + 1, n_wavelengths),
    indexed [z, y, x]: one bundle of parallel rays instead of a march per corner.

    The rays cross the planes of the axis ``a`` they cross fastest (the largest
    ``|to_sun_a| / h_a``, h the cell size, so that a slab's thin axis is taken however low the
    sun); ``(n + 1)^2`` of them (default n = 2R, at most one cell apart however oblique) cover
    where the corners' rays cross the first plane; each is cut to the box where it leaves
    through a side, integrated between successive planes by two-point Gauss-Legendre and summed
    from the sun's side, and each corner interpolates bilinearly between the rays on its own
    plane. In a homogeneous medium this is exact for every corner whose ray and its
    neighbours' leave the box through the face toward the sun (the centre of a slab); beside
    the box's edges, where the rays leave through different faces, it is first order there,
    as is the cache's own interpolation between corners across those shadow edges."""
    n = 2 * int(r) if n is None else int(n)
    lo, hi, q = _lattice(medium, r)
    dt = q.dtype
    size = hi - lo
    w = jnp.asarray(to_sun, dt)
    big = jnp.asarray(np.finfo(np.dtype(dt)).max, dt)
    sig = jax.vmap(jax.vmap(medium.sigma_t))
    jj = jnp.arange(n + 1, dtype=dt)

    def along(a):
        b, c = [k for k in range(3) if k != a]
        sgn = jnp.where(w[a] >= 0.0, 1.0, -1.0).astype(dt)
        wa = jnp.where(w[a] == 0.0, 1.0, w[a])
        s = jnp.stack([w[b] / wa, w[c] / wa])  # lateral shift per unit along a
        ell = jnp.sqrt(1.0 + jnp.sum(s * s))  # ray length per unit along a
        span = size[a] * s
        y_lo = jnp.stack([lo[b], lo[c]]) - jnp.maximum(span, 0.0)  # the rays' range at q_0
        y_hi = jnp.stack([hi[b], hi[c]]) - jnp.minimum(span, 0.0)
        dy = (y_hi - y_lo) / n
        yb, yc = y_lo[0] + jj * dy[0], y_lo[1] + jj * dy[1]
        # each ray inside the box's sides for x_a in [a_in, a_out] (slabs in the a-coordinate)
        def slab(y, s_k, lo_k, hi_k):
            s_safe = jnp.where(s_k == 0.0, 1.0, s_k)
            t0, t1 = (lo_k - y) / s_safe, (hi_k - y) / s_safe
            tol = 1e-6 * (hi_k - lo_k)  # a ray along a face is inside (rounding of y)
            inside = (y >= lo_k - tol) & (y <= hi_k + tol)
            a0 = jnp.where(s_k == 0.0, jnp.where(inside, -big, big), jnp.minimum(t0, t1))
            a1 = jnp.where(s_k == 0.0, jnp.where(inside, big, -big), jnp.maximum(t0, t1))
            return a0, a1

        b0, b1 = slab(yb, s[0], lo[b], hi[b])
        c0, c1 = slab(yc, s[1], lo[c], hi[c])
        a_in = q[0, a] + jnp.maximum(b0[:, None], c0[None, :])  # (n+1, n+1)
        a_out = q[0, a] + jnp.minimum(b1[:, None], c1[None, :])
        yy = jnp.stack([jnp.broadcast_to(yb[:, None], (n + 1, n + 1)),
                        jnp.broadcast_to(yc[None, :], (n + 1, n + 1))], -1)

        def point(x_a):  # (n+1, n+1) a-coordinates -> points on the rays
            lat = yy + (x_a - q[0, a])[..., None] * s[None, None, :]
            out = jnp.zeros((n + 1, n + 1, 3), dt).at[..., a].set(x_a)
            return out.at[..., b].set(lat[..., 0]).at[..., c].set(lat[..., 1])

        nxt = jnp.concatenate([q[1:, a], q[-1:, a]])  # the plane beyond each, toward +a
        prv = jnp.concatenate([q[:1, a], q[:-1, a]])
        other = jnp.where(sgn > 0, nxt, prv)  # the next plane toward the sun

        # cut where the ray leaves the box on its way to the sun; where it is still outside
        # (its corner's neighbours beside the faces away from the sun) the medium continues
        # from the faces (clamped samples), so that those rays stay smooth to interpolate
        # between: a corner's own ray is inside from the corner on
        lo_cut = jnp.where(sgn > 0, -big, a_in)
        hi_cut = jnp.where(sgn > 0, a_out, big)

        def segment(inp):
            xa, xo = inp
            e0 = jnp.clip(jnp.minimum(xa, xo), lo_cut, hi_cut)
            e1 = jnp.clip(jnp.maximum(xa, xo), lo_cut, hi_cut)
            mid, half = 0.5 * (e0 + e1), e1 - e0
            lo3, hi3 = lo[None, None, :], hi[None, None, :]
            v = sig(jnp.clip(point(mid - _GL * half), lo3, hi3)) + sig(
                jnp.clip(point(mid + _GL * half), lo3, hi3))
            return (0.5 * ell * half)[..., None] * v  # (n+1, n+1, n_wl)

        seg = jax.lax.map(segment, (q[:, a], other))  # (R+1, n+1, n+1, n_wl)
        tau_planes = jnp.where(sgn > 0, jnp.flip(jnp.cumsum(jnp.flip(seg, 0), axis=0), 0),
                               jnp.cumsum(seg, axis=0))

        idx = jnp.arange(r + 1)
        iy, ix = jnp.meshgrid(idx, idx, indexing="ij")

        def row(iz):
            lat = jnp.stack([ix.ravel(), iy.ravel(), jnp.full(ix.size, iz)], -1)  # x fastest
            p = q[lat, jnp.arange(3)[None, :]]
            i = lat[:, a]
            y0 = jnp.stack([p[:, b], p[:, c]], -1) - (p[:, a] - q[0, a])[:, None] * s[None, :]
            g = jnp.clip((y0 - y_lo[None, :]) / dy[None, :], 0.0, n)
            return _bilinear(tau_planes, i, g[:, 0], g[:, 1], n)

        return jax.lax.map(row, idx)  # (R+1, (R+1)^2, n_wl)

    rate = jnp.abs(w) / (size / r)
    out = jax.lax.switch(jnp.argmax(rate), [lambda a=a: along(a) for a in range(3)])
    return out.reshape(r + 1, r + 1, r + 1, -1)
