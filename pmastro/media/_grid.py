from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_float_array, check_bounds, check_nonnegative
from ..optics import Species
from ._base import AbstractDensityMedium, inside_box
from ._species import species_tuple


def _block_reduce(a, block: int, op, init):
    """Reduce ``a`` (3-D) over blocks of ``block`` voxels after a one-voxel dilation.

    The dilation makes each coarse value bound every trilinear interpolant whose 8 corners touch
    the block's world region (see ``Grid.majorant_at``).
    """
    dil = jax.lax.reduce_window(a, init, op, (3, 3, 3), (1, 1, 1), "SAME")
    pads = [(0, (-n) % block) for n in a.shape]
    dil = jnp.pad(dil, pads, mode="edge")
    c = [n // block for n in dil.shape]
    r = dil.reshape(c[0], block, c[1], block, c[2], block)
    return r.max(axis=(1, 3, 5)) if op is jax.lax.max else r.min(axis=(1, 3, 5))


def trilinear_corners(u, shape_xyz):
    """Flat indices (x fastest) and weights of the 8 trilinear corners of the point with lattice
    coordinates ``u`` (node ``i`` at ``u = i``) on a lattice of ``shape_xyz`` nodes; clamped to
    the edge nodes outside ``[0, n - 1]``, a single-node axis weighted on its one node. One
    gather with the indices reads all eight corners (faster than eight under XLA:CPU)."""
    nx, ny, nz = shape_xyz
    nmax = jnp.array([nx - 1, ny - 1, nz - 1], u.dtype)
    u = jnp.clip(u, 0.0, nmax)  # clamp-to-edge (a grid's half-voxel band at the faces)
    i0f = jnp.minimum(jnp.floor(u), jnp.maximum(nmax - 1.0, 0.0))
    f = u - i0f
    i0 = i0f.astype(jnp.int32)
    i1 = jnp.minimum(i0 + 1, jnp.array([nx - 1, ny - 1, nz - 1], jnp.int32))
    ix = jnp.stack([i0[0], i1[0]])
    iy = jnp.stack([i0[1], i1[1]])
    iz = jnp.stack([i0[2], i1[2]])
    wx = jnp.stack([1.0 - f[0], f[0]])
    wy = jnp.stack([1.0 - f[1], f[1]])
    wz = jnp.stack([1.0 - f[2], f[2]])
    flat = (iz[:, None, None] * ny + iy[None, :, None]) * nx + ix[None, None, :]
    w = wz[:, None, None] * wy[None, :, None] * wx[None, None, :]
    return flat.reshape(8), w.reshape(8)


class Grid(AbstractDensityMedium):
    """Voxel grid of density, trilinearly interpolated between cell centres.

    ``density`` has index order ``[z, y, x]`` (x fastest, as stored by ``numpy.save`` of a
    Mitsuba-style volume). Voxel ``i`` of ``n`` along an axis sits at
    ``lo + (i + 0.5) (hi - lo) / n``; inside the box but within half a voxel of a face the value
    is clamped to the edge sample; outside the box the density is zero.

    Coefficients: ``sigma_t = density * sigma_t`` (shorthand) or per species. A coarse
    majorant/minorant grid of ``majorant_block``^3-voxel cells is built at construction (it is
    differentiable-free: tracking only needs bounds), so delta/ratio tracking take long steps
    through empty space.
    """

    density: jnp.ndarray
    box: jnp.ndarray
    species: tuple[Species, ...]
    maj_grid: jnp.ndarray
    min_grid: jnp.ndarray
    majorant_block: int = eqx.field(static=True)

    def __init__(self, density, bounds, sigma_t=None, albedo=None, phase=None, *, emission=None,
                 species=None, majorant_block: int = 8):
        d = as_float_array("Grid.density", density)
        if d.ndim != 3:
            raise ValueError(
                f"Grid.density must be a 3-D array indexed [z, y, x], got shape {tuple(d.shape)}."
            )
        if min(d.shape) < 1:
            raise ValueError(f"Grid.density must not be empty, got shape {tuple(d.shape)}.")
        self.density = check_nonnegative("Grid.density", d)
        self.box = check_bounds("Grid.bounds", bounds)
        self.species = species_tuple("Grid", species, sigma_t, albedo, phase, emission)
        if len(self.species) != 1:
            raise ValueError(
                f"Grid holds one species (one density field), got {len(self.species)}; "
                "combine several grids with media.Sum."
            )
        if not isinstance(majorant_block, (int, np.integer)) or majorant_block < 1:
            raise ValueError(f"Grid.majorant_block={majorant_block!r} must be an integer >= 1.")
        self.majorant_block = int(majorant_block)
        dd = jax.lax.stop_gradient(self.density)
        self.maj_grid = _block_reduce(dd, self.majorant_block, jax.lax.max, -jnp.inf)
        self.min_grid = _block_reduce(dd, self.majorant_block, jax.lax.min, jnp.inf)

    @property
    def bounds(self):
        return self.box

    @property
    def shape_xyz(self):
        nz, ny, nx = self.density.shape
        return (nx, ny, nz)

    def _voxel_coords(self, x):
        n = jnp.array(self.shape_xyz, x.dtype)
        lo, hi = self.box[0], self.box[1]
        return (x - lo) / (hi - lo) * n - 0.5

    def _corners(self, x):
        """Flat indices of the 8 trilinear corners and their weights."""
        return trilinear_corners(self._voxel_coords(x), self.shape_xyz)

    def density_at(self, x):
        """Interpolated density at one point (0 outside the box)."""
        flat, w = self._corners(x)
        vals = self.density.reshape(-1).at[flat].get(mode="promise_in_bounds")  # one gather
        inside = inside_box(x, self.box)
        return jnp.where(inside, jnp.dot(w, vals), 0.0)

    def densities(self, x):
        return self.density_at(x)[None]

    def density_range(self, origin, direction, t0, t1):
        # global bounds; majorant_at below gives the tight, piecewise ones
        return jnp.max(self.maj_grid)[None], jnp.min(self.min_grid)[None]

    def _cell_size(self):
        n = jnp.array(self.shape_xyz, self.box.dtype)
        return (self.box[1] - self.box[0]) / n * self.majorant_block

    def majorant_at(self, origin, direction, t, t_end):
        """Bounds from the coarse cell that contains the ray at ``t`` (a 3-D DDA step)."""
        cs = self._cell_size().astype(origin.dtype)
        lo = self.box[0].astype(origin.dtype)
        cz, cy, cx = self.maj_grid.shape
        ncell = jnp.array([cx, cy, cz], jnp.int32)
        # nudge along the ray so a point on a cell face is assigned to the cell being entered
        eps = 1e-4 * jnp.min(cs)
        p = origin + (t + eps) * direction
        c = jnp.clip(jnp.floor((p - lo) / cs).astype(jnp.int32), 0, ncell - 1)
        maj = self.maj_grid[c[2], c[1], c[0]]
        mino = self.min_grid[c[2], c[1], c[0]]
        # exit distance of the cell along the ray
        face = lo + (c + (direction > 0).astype(jnp.int32)).astype(origin.dtype) * cs
        safe = jnp.where(jnp.abs(direction) > 1e-30, direction, 1.0)
        t_face = jnp.where(jnp.abs(direction) > 1e-30, (face - origin) / safe, jnp.inf)
        t_next = jnp.maximum(jnp.min(t_face), t + eps)
        xs = self._xs()[0]
        return maj * xs, mino * xs, t_next
