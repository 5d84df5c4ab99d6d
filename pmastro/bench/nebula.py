"""``pmastro bench nebula``: speed and accuracy of the nebula inversion.

Sections (``--sections``, comma separated; default all but the real-data ones):

- ``speed``: log-probability evaluations per second for a 6-parameter spherical shell on a
  64^2 image (64 line-of-sight nodes, PSF), vectorised (one jitted vmapped call per ensemble)
  against per walker; emcee seconds per step both ways (the speed-up) and effective samples
  per second of the vectorised sampler.
- ``coverage``: ``--nebulae`` random shells rendered with noise, each sampled with emcee to
  >= 50 autocorrelation times; the fraction of true parameters (and of the true mass integral)
  inside the 68 % and 95 % central credible intervals, with two-sided binomial tests.
- ``voxel``: inference/synthetic_voxel.toml at n = 32 and 64 (3 orthogonal views).
- ``axisym``: inference/synthetic_axisymmetric.toml (one view).
- ``ou5`` / ``m57``: the real-data specs (``pmastro fit`` + ``pmastro sample`` for Ou 5,
  ``pmastro fit`` for M57, evaluation only), reading ../shared/data when it is there.

Writes ``OUTDIR/bench_nebula.json`` (default /tmp/pmastro_bench_nebula) and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _shell_problem(n, nz, sigma, truth, rng, psf=1.0, radial=False):
    import jax.numpy as jnp

    from .. import nebula

    view = nebula.View(n, n, nz, 2.4, 1.2)
    cls = nebula.RadialEmissionImage if radial else nebula.EmissionImage
    model = cls(nebula.SphericalShellDensity(), view, power=2, psf_sigma_px=psf)
    P = nebula.Parameter
    space = nebula.ParamSpace(model.shapes, {
        "x0": P(0.0, -0.5, 0.5), "y0": P(0.0, -0.5, 0.5), "radius": P(0.5, 0.1, 1.0),
        "width": P(0.15, 0.02, 0.4), "log_peak": P(0.3, -5.0, 5.0), "sky": P(0.0, -1.0, 1.0)})
    clean = np.asarray(model({k: jnp.asarray(v) for k, v in truth.items()}))
    data = clean + sigma * rng.standard_normal(clean.shape)
    return model, space, data


def _timeit(f, reps):
    f()
    t = time.perf_counter()
    for _ in range(reps):
        f()
    return (time.perf_counter() - t) / reps


def bench_speed(walkers=32, steps=300, per_walker_steps=20, ess_steps=1500, radial=False):
    import emcee

    from .. import nebula

    truth = {"x0": 0.05, "y0": -0.03, "radius": 0.6, "width": 0.1, "log_peak": 0.0,
             "sky": 0.1}
    rng = np.random.default_rng(0)
    model, space, data = _shell_problem(64, 64, 0.02, truth, rng, radial=radial)
    noise = nebula.Noise(sigma=0.02)
    lp = nebula.make_log_prob(model, space, data, noise)
    vec = nebula.vectorized(lp)
    one = nebula.per_walker(lp)
    fit = nebula.fit_lm(model, space, data, noise)
    p0 = nebula.initial_ball(fit.theta, 0.1 * fit.stderr, walkers, space, rng)
    t_vec = _timeit(lambda: vec(p0), 5)
    t_one = _timeit(lambda: one(p0[0]), 20)
    out = {"image": "64x64, 64 nodes per ray, PSF sigma 1 px, 6 free parameters",
           "model": type(model).__name__,
           "walkers": walkers,
           "logprob_evals_per_s_vectorised": walkers / t_vec,
           "logprob_evals_per_s_per_walker": 1.0 / t_one}
    s = emcee.EnsembleSampler(walkers, space.ndim, vec, vectorize=True)
    t = time.perf_counter()
    s.run_mcmc(p0, steps, progress=False)
    sec_step_vec = (time.perf_counter() - t) / steps
    s1 = emcee.EnsembleSampler(walkers, space.ndim, one, vectorize=False)
    t = time.perf_counter()
    s1.run_mcmc(p0, per_walker_steps, progress=False)
    sec_step_one = (time.perf_counter() - t) / per_walker_steps
    out.update({"emcee_s_per_step_vectorised": sec_step_vec,
                "emcee_s_per_step_per_walker": sec_step_one,
                "emcee_speedup_vectorised": sec_step_one / sec_step_vec})
    s = emcee.EnsembleSampler(walkers, space.ndim, vec, vectorize=True)
    t = time.perf_counter()
    s.run_mcmc(p0, ess_steps, progress=False)
    dt = time.perf_counter() - t
    chain = s.get_chain()
    tau = nebula.autocorr(chain)
    burn = int(np.ceil(2 * tau.max()))
    ess = walkers * (ess_steps - burn) / tau.max()
    out.update({"ess_run_steps": ess_steps, "tau": tau.tolist(),
                "tau_reliable": bool(ess_steps >= 50 * tau.max()),
                "effective_samples": ess, "effective_samples_per_s": ess / dt,
                "ess_run_seconds": dt})
    return out


def bench_coverage(k=20, n=24, nz=24, sigma=0.05, walkers=24, steps=1500, max_steps=6000,
                   seed=123, progress=True):
    import jax
    import jax.numpy as jnp
    from scipy.stats import binomtest

    from .. import nebula

    rng = np.random.default_rng(seed)
    labels = None
    inside68, inside95, rows = [], [], []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=k, desc="coverage", unit="nebula")
    for i in range(k):
        truth = {"x0": rng.uniform(-0.1, 0.1), "y0": rng.uniform(-0.1, 0.1),
                 "radius": rng.uniform(0.4, 0.7), "width": rng.uniform(0.06, 0.15),
                 "log_peak": rng.uniform(-0.5, 0.5), "sky": rng.uniform(0.0, 0.2)}
        model, space, data = _shell_problem(n, nz, sigma, truth, rng, psf=0.8)
        labels = space.labels + ["mass"]
        noise = nebula.Noise(sigma=sigma)
        fit = nebula.fit_lm(model, space, data, noise)
        lp = nebula.make_log_prob(model, space, data, noise)
        import emcee

        s = emcee.EnsembleSampler(walkers, space.ndim, nebula.vectorized(lp), vectorize=True)
        s.random_state = np.random.RandomState(seed + i).get_state()
        p0 = nebula.initial_ball(fit.theta, 0.1 * fit.stderr, walkers, space, rng)
        state = s.run_mcmc(p0, steps, progress=False)
        while True:
            tau = nebula.autocorr(s.get_chain())
            if s.iteration >= 50 * tau.max() or s.iteration >= max_steps:
                break
            state = s.run_mcmc(state, 500, progress=False)
        burn = int(np.ceil(2 * tau.max()))
        flat = s.get_chain(discard=burn, thin=max(1, int(tau.max() / 2)), flat=True)
        mint = jax.jit(lambda ths, model=model, space=space: jax.lax.map(
            lambda th: model.mass_integral(space.unpack(th)), ths, batch_size=64))
        masses = np.asarray(mint(jnp.asarray(flat)))
        t_mass = float(model.mass_integral({k_: jnp.asarray(v) for k_, v in truth.items()}))
        tv = np.concatenate([space.pack(truth), [t_mass]])
        samp = np.concatenate([flat, masses[:, None]], 1)
        q = np.percentile(samp, [2.5, 16, 84, 97.5], axis=0)
        inside68.append((tv > q[1]) & (tv < q[2]))
        inside95.append((tv > q[0]) & (tv < q[3]))
        rows.append({"truth": tv.tolist(), "steps": int(s.iteration), "max_tau": float(tau.max()),
                     "converged_50tau": bool(s.iteration >= 50 * tau.max()),
                     "fit_result": fit.result})
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    i68, i95 = np.array(inside68), np.array(inside95)
    per = {}
    for j, lab in enumerate(labels):
        per[lab] = {"in68": int(i68[:, j].sum()), "in95": int(i95[:, j].sum()),
                    "p68": binomtest(int(i68[:, j].sum()), k, 0.68).pvalue,
                    "p95": binomtest(int(i95[:, j].sum()), k, 0.95).pvalue}
    n_all = i68.size
    return {"nebulae": k, "image": f"{n}x{n}, {nz} nodes, PSF 0.8 px, sigma {sigma}",
            "walkers": walkers, "per_quantity": per,
            "pooled": {"n": n_all, "in68": int(i68.sum()), "in95": int(i95.sum()),
                       "frac68": float(i68.mean()), "frac95": float(i95.mean()),
                       "p68": binomtest(int(i68.sum()), n_all, 0.68).pvalue,
                       "p95": binomtest(int(i95.sum()), n_all, 0.95).pvalue},
            "all_converged_50tau": all(r["converged_50tau"] for r in rows), "runs": rows}


def bench_spec_fit(spec, outdir, overrides=None):
    from ..nebula import _spec
    from ..nebula.cli import _write_images, fit_summary, run_fit, write_json

    problem = _spec.load(spec)
    if overrides:
        problem = overrides(problem)
    res, dt = run_fit(problem)
    s = fit_summary(problem, res, dt)
    outdir.mkdir(parents=True, exist_ok=True)
    _write_images(problem, res, outdir)
    write_json(outdir / "summary.json", s)
    return s


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="pmastro bench nebula")
    p.add_argument("--sections", default="speed,coverage,voxel,axisym")
    p.add_argument("--nebulae", type=int, default=20)
    p.add_argument("--voxel-sizes", default="32,64")
    p.add_argument("-o", "--outdir", default="/tmp/pmastro_bench_nebula")
    args = p.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    out = Path(args.outdir)
    out.mkdir(parents=True, exist_ok=True)
    sections = [s for s in args.sections.split(",") if s]
    import os

    res = {"machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                      f"{os.cpu_count()} CPUs, jax {jax.__version__} "
                      f"({jax.devices()[0].platform}), float64",
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "load_average_at_start": os.getloadavg()}
    path = out / "bench_nebula.json"

    def save():
        from ..nebula.cli import write_json

        write_json(path, res)

    if "speed" in sections:
        for radial in (True, False):
            key = "speed_radial" if radial else "speed_pixels"
            res[key] = bench_speed(radial=radial, ess_steps=4000 if radial else 800)
            print(json.dumps(res[key], indent=1), flush=True)
            save()
    if "voxel" in sections:
        import dataclasses

        res["voxel"] = {}
        for n in [int(v) for v in args.voxel_sizes.split(",")]:
            from .. import nebula

            def over(pr, n=n):
                m = dataclasses.replace(pr.model, n=n)
                full = np.load(ROOT / "models/nebulae/shell_density.npy").astype(float)
                k = full.shape[0] // n
                truth = full.reshape(n, k, n, k, n, k).mean(axis=(1, 3, 5))
                import jax.numpy as jnp

                clean = np.asarray(m.images_of(jnp.asarray(truth)))
                sig = 1e-3 * clean.max()
                data = clean + sig * np.random.default_rng(0).standard_normal(clean.shape)
                sp = nebula.ParamSpace(m.shapes, {"log_n": nebula.Parameter(-3.0, -50, 10)})
                return dataclasses.replace(pr, model=m, space=sp, data=data, truth_density=truth,
                                           noise=nebula.Noise(sigma=sig))

            s = bench_spec_fit(ROOT / "inference/synthetic_voxel.toml", out / f"voxel{n}", over)
            res["voxel"][str(n)] = {k: s[k] for k in ("relative_l2_density_error", "seconds",
                                                      "num_steps", "result", "grid")}
            print(f"voxel {n}^3:", res["voxel"][str(n)], flush=True)
            save()
    if "axisym" in sections:
        s = bench_spec_fit(ROOT / "inference/synthetic_axisymmetric.toml", out / "axisym")
        res["axisym"] = {k: s[k] for k in ("relative_l2_density_error", "seconds", "num_steps",
                                           "result")}
        print("axisymmetric:", res["axisym"], flush=True)
        save()
    if "coverage" in sections:
        res["coverage"] = bench_coverage(k=args.nebulae)
        print(json.dumps({k: v for k, v in res["coverage"].items() if k != "runs"}, indent=1),
              flush=True)
        save()
    for name, spec in (("ou5", "ou5_halpha.toml"), ("m57", "m57_shell.toml")):
        if name not in sections:
            continue
        from ..nebula.cli import fit_main, sample_main

        if not (ROOT.parent / "shared/data/nebula").exists():
            print(f"{name}: ../shared/data/nebula is not present: skipped")
            continue
        d = out / name
        fit_main([str(ROOT / "inference" / spec), "-o", str(d / "fit")])
        res[name] = {"fit": json.loads((d / "fit/summary.json").read_text())}
        if name == "ou5":
            args = [str(ROOT / "inference" / spec), "-o", str(d / "sample"), "--no-progress"]
            rc = sample_main(args)
            if rc == 3:  # shorter than 50 tau: say so, and summarise it (forced) for the record
                res[name]["sample_refused"] = json.loads((d / "sample/summary.json").read_text())
                sample_main([*args, "--resume", "--force"])
            res[name]["sample"] = json.loads((d / "sample/summary.json").read_text())
        save()
    print(f"wrote {path}")
    return 0
