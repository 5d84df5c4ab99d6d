"""Error of the light cache's corners and lookups, built from one bundle of rays or by corner
marches, in a smooth ellipsoidal shell (the medium of tests/render/test_lightcache.py).

    taskset -c 0 python benchmarks/scripts/light_cache_bundle_error.py [--sizes 8,16,32,64]

Per cache resolution R: (1) at the (R + 1)^3 corners, the largest and mean |tau - tau_ref| / max
tau_ref of the bundle and of 2R-step marches, tau_ref a 4096-step march; (2) at 4000 random
points, the rms and largest transmittance error of ``SingleScattering``'s cache lookup with
either build, against 2048-step marches (R <= 48); (3) the same lookups for a directional
light on nebula-shell's grid under two suns (the marched cache with 128 steps per corner).
Float64.
"""

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)


from pmastro import media, phase  # noqa: E402
from pmastro.integrators import SingleScattering  # noqa: E402
from pmastro.integrators import _deterministic as D  # noqa: E402
from pmastro.integrators._lightcache import point_light_tau  # noqa: E402
from pmastro.lights import DirectionalLight, PointLight  # noqa: E402
from pmastro.scene import Scene  # noqa: E402
from pmastro.transmittance import RayMarching  # noqa: E402

POS = [0.11, 0.07, -0.05]  # the star: inside the shell, off its centre and off the lattices


def _shell(width):  # the smooth medium of tests/render/test_lightcache.py
    return media.EllipsoidalShell([0.6, 0.5, 0.4], width, sigma_t=6.0, albedo=0.8,
                                  phase=phase.Isotropic(), center=[0.05, -0.02, 0.0],
                                  orientation=[0.3, 0.4, 0.0])


def corners(box, r):  # the cache's lattice, [z, y, x]
    c = [np.arange(r + 1) / r * (box[1, k] - box[0, k]) + box[0, k] for k in range(3)]
    z, y, x = np.meshgrid(c[2], c[1], c[0], indexing="ij")
    return np.stack([x, y, z], -1)


def marched(medium, pts, steps):
    light = PointLight(POS, 1.0)

    def one(p):
        wi, _, dist = light.sample(p, None)
        return RayMarching(steps).optical_depth(medium, p, wi, dist)[0][0]

    pts = np.asarray(pts).reshape(-1, 3)
    pad = (-len(pts)) % 512
    x = jnp.asarray(np.concatenate([pts, np.repeat(pts[:1], pad, 0)]).reshape(-1, 512, 3))
    return np.asarray(jax.lax.map(jax.vmap(one), x)).ravel()[: len(pts)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="8,16,32,64")
    a = ap.parse_args()
    for width in (0.12, 0.3):
        m = _shell(width)
        box = np.asarray(m.bounds)
        print(f"\nshell width {width}\n")
        print("| R | bundle corners: max / mean | march 2R corners: max / mean |")
        print("|---|---|---|")
        for r in (int(x) for x in a.sizes.split(",")):
            pts = corners(box, r)
            ref = marched(m, pts, 4096)
            b = np.asarray(point_light_tau(m, jnp.asarray(POS), r))[..., 0].ravel()
            mc = marched(m, pts, 2 * r)
            s = ref.max()
            print(f"| {r} | {np.abs(b - ref).max() / s:.2e} / {np.abs(b - ref).mean() / s:.2e} "
                  f"| {np.abs(mc - ref).max() / s:.2e} / {np.abs(mc - ref).mean() / s:.2e} |",
                  flush=True)
        sc = Scene(m, PointLight(POS, 1.0))
        x = np.random.default_rng(1).uniform(box[0], box[1], (4000, 3))
        ref = marched(m, x, 2048)
        print("\n| R | lookup T error, march 2R: rms / max | bundle: rms / max |\n|---|---|---|")
        for r in (16, 32, 48):
            row = []
            for bundle in (False, True):
                D.CACHE_BUNDLE = "always" if bundle else "never"
                integ = SingleScattering(8, light_cache=r, shadow=RayMarching(2 * r))
                tab = integ.prepare(sc)[0]
                look = jax.vmap(lambda p, integ=integ, tab=tab, sc=sc:
                                integ._cached_tau(sc, tab, p))
                e = np.abs(np.exp(-np.asarray(look(jnp.asarray(x)))[:, 0]) - np.exp(-ref))
                row.append(f"{np.sqrt(np.mean(e ** 2)):.2e} / {e.max():.2e}")
            D.CACHE_BUNDLE = "grids"
            print(f"| {r} | {row[0]} | {row[1]} |", flush=True)

    directional()


def directional():
    root = Path(__file__).resolve().parents[2]
    dens = np.load(root / "models/nebulae/shell_density.npy")
    box = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    x = np.random.default_rng(2).uniform(box[0], box[1], (4096, 3))
    print("\nnebula-shell grid, directional light\n")
    print("| to_sun | R | lookup T rms, march 128 | bundle | ratio |\n|---|---|---|---|---|")
    for w in ([0.9, 0.1, 0.42], [0.3, 0.2, 0.93]):
        sc = Scene(media.Grid(dens, box, sigma_t=8.0, albedo=0.8, phase=phase.Isotropic()),
                   DirectionalLight(w, 1.0))
        light = sc.delta_lights[0]

        def fine(p, sc=sc, light=light):
            return RayMarching(2048).optical_depth(sc.medium, p, light.to_sun, jnp.inf)[0][0]

        ref = np.asarray(jax.lax.map(jax.vmap(fine), jnp.asarray(x).reshape(16, -1, 3))).ravel()
        for r in (32, 48, 64):
            out = []
            for bundle in (False, True):
                D.CACHE_BUNDLE = "always" if bundle else "never"
                integ = SingleScattering(8, light_cache=r, shadow=RayMarching(128))
                tab = integ.prepare(sc)[0]
                look = jax.vmap(lambda p, integ=integ, tab=tab, sc=sc:
                                integ._cached_tau(sc, tab, p))
                t = np.asarray(look(jnp.asarray(x)))[:, 0]
                out.append(np.sqrt(np.mean((np.exp(-t) - np.exp(-ref)) ** 2)))
            D.CACHE_BUNDLE = "grids"
            print(f"| {w} | {r} | {out[0]:.3e} | {out[1]:.3e} | {out[1] / out[0]:.2f} |",
                  flush=True)


if __name__ == "__main__":
    main()
