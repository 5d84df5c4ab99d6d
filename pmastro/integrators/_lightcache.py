"""Shadow optical depth of a point light on the light cache's lattice, from one bundle of rays.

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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_GL = 0.5 / np.sqrt(3.0)  # two-point Gauss-Legendre nodes on [-1/2, 1/2] (weights 1/2 each)


def point_light_tau(medium, position, r: int, m: int | None = None):
    """Optical depth from ``position`` (strictly inside ``medium.bounds``) to each of the
    (R + 1)^3 corners of the R^3 cells over ``medium.bounds``, shape
    (R + 1, R + 1, R + 1, n_wavelengths), indexed [z, y, x]; ``m`` directions per side of
    each cube-map face (default R: with the light at the box's centre the rays then cross the
    farthest planes one lattice spacing apart)."""
    m = int(r) if m is None else int(m)
    box = medium.bounds
    dt = box.dtype
    lo, hi = box[0], box[1]
    pos = jnp.asarray(position, dt)
    size = hi - lo
    q = lo[None, :] + (jnp.arange(r + 1, dtype=dt) / r)[:, None] * size[None, :]  # (R+1, 3)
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
    # largest offset from the light
    idx = jnp.arange(r + 1)
    iy, ix = jnp.meshgrid(idx, idx, indexing="ij")
    n_wl = planes[0].shape[-1]

    def row(iz):
        lat = jnp.stack([ix.ravel(), iy.ravel(), jnp.full(ix.size, iz)], -1)  # x fastest
        delta = q[lat, jnp.arange(3)[None, :]] - pos[None, :]
        axis = jnp.argmax(jnp.abs(delta), axis=1)  # ties: the first axis
        tau = jnp.zeros((lat.shape[0], n_wl), dt)
        for a in range(3):
            b, c = [k for k in range(3) if k != a]
            da = delta[:, a]
            da_safe = jnp.where(da == 0.0, 1.0, da)
            u, v = delta[:, b] / da_safe, delta[:, c] / da_safe
            gu = jnp.clip((u + 1.0) * (0.5 * m), 0.0, m)
            gv = jnp.clip((v + 1.0) * (0.5 * m), 0.0, m)
            ju = jnp.minimum(jnp.floor(gu), m - 1).astype(jnp.int32)
            jv = jnp.minimum(jnp.floor(gv), m - 1).astype(jnp.int32)
            fu, fv = (gu - ju)[:, None], (gv - jv)[:, None]
            tab, i = planes[a], lat[:, a]
            val = ((1 - fu) * (1 - fv) * tab[i, ju, jv] + fu * (1 - fv) * tab[i, ju + 1, jv]
                   + (1 - fu) * fv * tab[i, ju, jv + 1] + fu * fv * tab[i, ju + 1, jv + 1])
            ell = jnp.sqrt(1.0 + u * u + v * v)[:, None]
            tau = jnp.where(((axis == a) & (da != 0.0))[:, None], ell * val, tau)
        return tau

    return jax.lax.map(row, idx).reshape(r + 1, r + 1, r + 1, n_wl)
