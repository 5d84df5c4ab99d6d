"""Small synthetic problems shared by the nebula tests."""

import jax.numpy as jnp
import numpy as np

from pmastro import nebula

TRUTH = {"x0": 0.05, "y0": -0.03, "radius": 0.6, "width": 0.1, "log_peak": 0.0, "sky": 0.1}


def shell_problem(n=24, nz=24, sigma=0.03, seed=0, psf=None):
    view = nebula.View(n, n, nz, 2.4, 1.2)
    model = nebula.EmissionImage(nebula.SphericalShellDensity(), view, power=2,
                                 psf_sigma_px=psf)
    P = nebula.Parameter
    space = nebula.ParamSpace(model.shapes, {
        "x0": P(0.0, -0.5, 0.5), "y0": P(0.0, -0.5, 0.5), "radius": P(0.5, 0.1, 1.0),
        "width": P(0.15, 0.02, 0.4), "log_peak": P(0.3, -5.0, 5.0), "sky": P(0.0, -1.0, 1.0)})
    clean = np.asarray(model({k: jnp.asarray(v) for k, v in TRUTH.items()}))
    data = clean + sigma * np.random.default_rng(seed).standard_normal(clean.shape)
    return model, space, data, sigma


SPEC = """
name = "small_shell"
[data.synthetic]
seed = 1
sigma = 0.05
truth = {{ x0 = 0.05, y0 = -0.03, radius = 0.6, width = 0.1, log_peak = 0.0, sky = 0.1 }}
[model]
type = "spherical_shell"
height = {n}
width = {n}
nz = {n}
extent = 2.4
depth = 1.2
[params]
x0 = {{ init = 0.0, bounds = [-0.5, 0.5] }}
y0 = {{ init = 0.0, bounds = [-0.5, 0.5] }}
radius = {{ init = 0.5, bounds = [0.1, 1.0] }}
width = {{ init = 0.15, bounds = [0.02, 0.4] }}
log_peak = {{ init = 0.3, bounds = [-5.0, 5.0] }}
sky = {{ init = 0.0, bounds = [-1.0, 1.0] }}
[sampler]
walkers = 12
steps = {steps}
seed = 3
report_every = {report}
"""


def write_spec(path, n=16, steps=200, report=50, **subs):
    text = SPEC.format(n=n, steps=steps, report=report)
    for old, new in subs.items():
        text = text.replace(old, new)
    path.write_text(text)
    return path
