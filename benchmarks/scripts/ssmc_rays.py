"""SingleScatteringMC on single rays of a homogeneous cube against an independent quadrature.

    python benchmarks/scripts/ssmc_rays.py

Box [-1, 1]^3, HG g = 0.5, albedo 0.8, a star of intensity 10 at the centre or at z = 0.9, one
ray off every axis, sigma_t = 2, 1e-8, 500. Prints an 800k-point numpy trapezoid of the
single-scattering integral (geometric spacing at the entry, uniform elsewhere), the
deterministic estimator (4096 equiangular nodes, closed-form optical depths), and the mean and
standard error of 200000 SingleScatteringMC samples. Float64.
"""

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro import media, phase  # noqa: E402
from pmastro.integrators import SingleScattering, SingleScatteringMC  # noqa: E402
from pmastro.lights import PointLight  # noqa: E402
from pmastro.scene import Scene  # noqa: E402

G, ALB, I0 = 0.5, 0.8, 10.0


def hg(c):
    return (1 - G * G) / (4 * np.pi * (1 + G * G - 2 * G * c) ** 1.5)


def quadrature(st, lp, o, d):
    tl, th = (np.array([-1.0] * 3) - o) / d, (np.array([1.0] * 3) - o) / d
    t0, t1 = np.max(np.minimum(tl, th)), np.min(np.maximum(tl, th))
    s = np.concatenate([t0 + np.geomspace(1e-12, t1 - t0, 400000),
                        np.linspace(t0, t1, 400000)])
    s = np.unique(np.clip(s, t0, t1))
    x = o[None] + s[:, None] * d[None]
    v = lp[None] - x
    r = np.linalg.norm(v, axis=1)
    f = np.exp(-st * (s - t0)) * st * ALB * hg((v / r[:, None]) @ d) * I0 / r**2 * np.exp(-st * r)
    return np.trapezoid(f, s)


def main():
    o = np.array([0.05, 0.02, 4.0])
    d = np.array([0.01, -0.02, -1.0]) / np.linalg.norm([0.01, -0.02, -1.0])
    for st in (2.0, 1e-8, 500.0):
        for lp in (np.array([0.0, 0.0, 0.9]), np.zeros(3)):
            sc = Scene(media.Homogeneous(st, ALB, phase.HenyeyGreenstein(G),
                                         bounds=[[-1.0] * 3, [1.0] * 3]), PointLight(lp, I0))
            mc = SingleScatteringMC()
            n = 200000
            v = np.asarray(jax.jit(jax.vmap(lambda k, sc=sc, mc=mc: mc.radiance(
                sc, jnp.asarray(o), jnp.asarray(d), k, None)))(
                jax.random.split(jax.random.key(1), n)))[:, 0]
            det = float(SingleScattering(4096, sampling="equiangular").radiance(
                sc, jnp.asarray(o), jnp.asarray(d), None, None)[0])
            print(f"sigma_t {st:g} star {lp}: quadrature {quadrature(st, lp, o, d):.7e}, "
                  f"deterministic {det:.7e}, MC {v.mean():.6e} +- {v.std() / np.sqrt(n):.1e}",
                  flush=True)


if __name__ == "__main__":
    main()
