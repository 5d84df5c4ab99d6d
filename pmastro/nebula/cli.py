"""``pmastro fit SPEC.toml -o OUTDIR`` and ``pmastro sample SPEC.toml -o OUTDIR [--resume]``.

Both write into OUTDIR (atomically): ``summary.json``, FITS images of the data, fit and
residuals (the data's WCS kept), ``fit.exr`` (data / model / residual channels) and PNG
figures. ``sample`` keeps the chain in ``chain.h5`` (emcee HDF5 backend); SIGINT/SIGTERM stop
it after the step in progress is written, and ``--resume`` continues it with no lost samples.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

EXIT_INTERRUPTED = 130
EXIT_NOT_CONVERGED = 3


def _jax():
    import jax

    jax.config.update("jax_enable_x64", True)  # inference in float64
    return jax


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(type(o).__name__)


def write_json(path, obj):
    from ..io import atomic_write

    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=2, default=_json_default, allow_nan=True)
        f.write("\n")


def _write_fits(path, image, header=None):
    from astropy.io import fits

    from ..io import atomic_path

    hdr = None
    if header is not None:
        from astropy.wcs import WCS

        from ._spec import wcs_of

        w: WCS = wcs_of(header)
        hdr = w.to_header() if image.ndim == 2 else None
    with atomic_path(path) as tmp:
        fits.PrimaryHDU(np.asarray(image, np.float32), header=hdr).writeto(tmp, overwrite=True)


def _plot(path, panels, titles):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io import atomic_path

    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2))
    for ax, img, t in zip(np.atleast_1d(axes), panels, titles, strict=True):
        im = ax.imshow(img, origin="upper", cmap="RdBu_r" if "resid" in t else "magma")
        ax.set_title(t, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _pixel_scale_arcsec(problem):
    ms = problem.mass
    if "pixel_scale_arcsec" in ms:
        return float(ms["pixel_scale_arcsec"])
    if problem.header is None:
        return None
    from ._spec import wcs_of

    scales = wcs_of(problem.header).proj_plane_pixel_scales()
    return float(np.mean([q.to_value("arcsec") for q in scales]))


def mass_model(problem, fit_image_nebula=None):
    """Physical-mass ingredients for a recombination-line emission model, or None.

    Returns a dict with the assumptions and a function ``(I_world, f, D_pc) -> M [Msun]``.
    """
    from ._models import EmissionImage, RadialEmissionImage
    from ._physics import ARCSEC, PC, halpha_emissivity

    ms = problem.mass
    model = problem.model
    if not isinstance(model, (EmissionImage, RadialEmissionImage)) or "distance_pc" not in ms:
        return None
    pix = _pixel_scale_arcsec(problem)
    if pix is None or "assumed_flux_w_m2" not in ms or model.power != 2:
        return None
    T = float(ms.get("temperature_k", 1e4))
    j = halpha_emissivity(T)
    omega = (pix * ARCSEC) ** 2
    F = float(ms["assumed_flux_w_m2"])
    # calibration C [image units per W m^-2 sr^-1] from the assumed total line flux
    C = float(np.sum(fit_image_nebula)) * omega / F
    px_per_world = model.view.width / model.view.extent
    mu, x_e = float(ms.get("mu", 1.4)), float(ms.get("x_e", 1.1))
    e = model.emissivity

    def mass(I_world, f, D_pc):
        from ._physics import M_H, M_SUN

        ell = np.asarray(D_pc) * PC * pix * ARCSEC * px_per_world  # metres per world unit
        n_scale = np.sqrt(e / (C * j * ell * f * x_e))
        return f * mu * M_H * n_scale * np.asarray(I_world) * ell**3 / M_SUN

    info = {"emissivity_W_m3_sr": j, "temperature_k": T, "pixel_scale_arcsec": pix,
            "assumed_total_line_flux_W_m2": F, "calibration_image_units_per_W_m2_sr": C,
            "mu": mu, "x_e": x_e, "distance_pc": float(ms["distance_pc"]),
            "distance_sigma_pc": float(ms.get("distance_sigma_pc", 0.0)),
            "filling_factor": ms["filling_factor"], "note": ms.get("note", "")}
    return info, mass


def _nebula_image(problem, params):
    import jax.numpy as jnp

    p = {k: jnp.asarray(v) for k, v in params.items()}
    p["sky"] = jnp.zeros_like(p["sky"])
    return np.asarray(problem.model(p))


def _write_images(problem, fit, out: Path):
    from ..io import write_exr

    data = problem.data
    if data.ndim == 2:
        _write_fits(out / "data.fits", data, problem.header)
        _write_fits(out / "fit.fits", fit.image, problem.header)
        _write_fits(out / "residuals.fits", fit.residuals, problem.header)
        _write_fits(out / "normalised_residuals.fits", fit.normalised_residuals, problem.header)
        write_exr(out / "fit.exr", {"data": data, "model": fit.image,
                                    "residual": fit.residuals})
        _plot(out / "fit.png", [data, fit.image, fit.normalised_residuals],
              ["data", "model", "resid / sigma"])
    else:
        for i, v in enumerate(problem.model.views):
            write_exr(out / f"fit_view_{v}.exr", {"data": data[i], "model": fit.image[i],
                                                  "residual": fit.residuals[i]})
        _write_fits(out / "fit.fits", fit.image)
        _write_fits(out / "residuals.fits", fit.residuals)
        panels = [data[i] for i in range(len(data))] + [fit.normalised_residuals[0]]
        _plot(out / "fit.png", panels, [f"data {v}" for v in problem.model.views]
              + ["resid / sigma (view 0)"])


def run_fit(problem):
    """Fit as the spec says; returns (FitResult, seconds)."""
    _jax()
    from ._fit import fit_lm, fit_matrix_free, fit_shell_to_voxel_views, regulariser
    from ._models import VoxelImages

    f = problem.fit
    t0 = time.perf_counter()
    kw = {k: f[k] for k in ("rtol", "atol", "max_steps") if k in f}
    if f["solver"] == "levenberg_marquardt":
        res = fit_lm(problem.model, problem.space, problem.data, problem.noise,
                     mask=problem.mask, **kw)
    else:
        key = "log_n"
        reg = ref = theta0 = None
        if isinstance(problem.model, VoxelImages) and f.get("init", "constant") == "shell":
            # a parametric shell first: start and reference (log-ratio smoothness) of the grid
            shell_theta, ref = fit_shell_to_voxel_views(problem.model, problem.data,
                                                        problem.noise)
            problem.extra["shell_fit"] = shell_theta
            theta0 = ref.ravel()
        if key in problem.space.free_names:
            reg = regulariser(f.get("regularisation", "none"), float(f.get("weight", 0.0)), key,
                              reference=ref)
        res = fit_matrix_free(problem.model, problem.space, problem.data, problem.noise,
                              reg=reg, mask=problem.mask, solver=f["solver"], theta0=theta0,
                              **kw)
    dt = time.perf_counter() - t0
    return res, dt


def fit_summary(problem, res, seconds):
    import jax
    import jax.numpy as jnp

    from ._models import VoxelImages

    s = {"spec": problem.path, "name": problem.name, "solver": problem.fit["solver"],
         "result": res.result, "successful": res.successful, "num_steps": res.num_steps,
         "seconds": seconds, "chi2": res.chi2, "dof": res.dof,
         "noise": {"model": problem.noise.kind, "sigma": problem.noise.sigma}}
    space = problem.space
    if isinstance(problem.model, VoxelImages):
        s["grid"] = {"n": problem.model.n, "views": list(problem.model.views),
                     "init": problem.fit.get("init", "constant")}
        if "shell_fit" in problem.extra:
            s["grid"]["shell_fit"] = dict(zip(["x0", "y0", "z0", "radius", "width", "log_peak"],
                                              problem.extra["shell_fit"].tolist(), strict=True))
    if problem.truth_density is not None and "log_n" in res.params:
        dens = np.exp(res.params["log_n"])
        t = problem.truth_density
        s["relative_l2_density_error"] = float(np.linalg.norm(dens - t) / np.linalg.norm(t))
    if isinstance(problem.model, VoxelImages):
        return s
    s["parameters"] = {}
    err = res.stderr
    for i, lab in enumerate(space.labels):
        if i >= 64:
            break
        d = {"value": float(res.theta[i])}
        if err is not None:
            d["stderr"] = float(err[i])
        s["parameters"][lab] = d
    if res.covariance is not None and space.ndim <= 64:
        s["covariance"] = res.covariance
    if hasattr(problem.model, "mass_integral"):
        mfun = lambda th: problem.model.mass_integral(space.unpack(th))  # noqa: E731
        th = jnp.asarray(res.theta)
        m = float(mfun(th))
        s["mass_integral_world"] = {"value": m}
        if res.covariance is not None:
            g = np.asarray(jax.grad(mfun)(th))
            s["mass_integral_world"]["stderr"] = float(np.sqrt(g @ res.covariance @ g))
        if problem.truth is not None:
            tp = {k: jnp.asarray(v) for k, v in problem.truth.items()}
            s["mass_integral_world"]["truth"] = float(problem.model.mass_integral(tp))
    if problem.truth is not None:
        tt = space.pack(problem.truth)
        s["truth"] = {lab: float(tt[i]) for i, lab in enumerate(space.labels) if i < 64}
        if err is not None:
            s["pull"] = {lab: float((res.theta[i] - tt[i]) / err[i])
                         for i, lab in enumerate(space.labels) if i < 64}
    return s


def _parser(prog, sample=False):
    p = argparse.ArgumentParser(prog=prog)
    p.add_argument("spec", help="inference/X.toml")
    p.add_argument("-o", "--outdir", required=True)
    if sample:
        p.add_argument("--resume", action="store_true",
                       help="continue the chain in OUTDIR/chain.h5")
        p.add_argument("--force", action="store_true",
                       help="summarise even if the chain is shorter than 50 tau")
        p.add_argument("--no-progress", action="store_true")
    return p


def _load(spec):
    from ..spec import SpecError
    from ._spec import load

    try:
        return load(spec)
    except SpecError as e:
        print(f"pmastro: error: {e}", file=sys.stderr)
        return None


def fit_main(argv: list[str]) -> int:
    args = _parser("pmastro fit").parse_args(argv)
    _jax()
    problem = _load(args.spec)
    if problem is None:
        return 2
    out = Path(args.outdir)
    out.mkdir(parents=True, exist_ok=True)
    print(f"fit: {problem.name}: {problem.space.ndim} free parameters, solver "
          f"{problem.fit['solver']} ...", flush=True)
    res, dt = run_fit(problem)
    s = fit_summary(problem, res, dt)
    if problem.model.__class__.__name__ in ("EmissionImage", "RadialEmissionImage"):
        mm = mass_model(problem, _nebula_image(problem, res.params))
        if mm is not None:
            info, mass = mm
            f = float(np.sqrt(np.prod(info["filling_factor"])))
            s["mass_msun_at_map"] = {"value": float(mass(s["mass_integral_world"]["value"], f,
                                                        info["distance_pc"])),
                                     "filling_factor": f, "assumptions": info}
    _write_images(problem, res, out)
    write_json(out / "summary.json", s)
    npix = problem.data.size if problem.mask is None else int(np.sum(problem.mask))
    print(f"fit: {res.result} in {res.num_steps} steps, {dt:.1f} s, chi2 / pixels = "
          f"{res.chi2 / npix:.3f}; wrote {out}/summary.json", flush=True)
    if "relative_l2_density_error" in s:
        print(f"fit: relative L2 density error {s['relative_l2_density_error']:.4f}")
    import optimistix as optx

    max_steps_msg = str(optx.RESULTS[optx.RESULTS.nonlinear_max_steps_reached])
    # the step budget of a matrix-free grid fit is a setting, not a failure
    return 0 if (res.successful or res.result == max_steps_msg) else 1


def _corner(path, samples, labels, truths=None):
    import matplotlib

    matplotlib.use("Agg")
    import corner
    import matplotlib.pyplot as plt

    from ..io import atomic_path

    fig = corner.corner(samples, labels=labels, truths=truths, quantiles=[0.16, 0.5, 0.84])
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def sample_main(argv: list[str]) -> int:
    args = _parser("pmastro sample", sample=True).parse_args(argv)
    jax = _jax()
    import jax.numpy as jnp

    from ._fit import fit_lm
    from ._posterior import (
        ChainTooShort,
        check_converged,
        initial_ball,
        make_log_prob,
        run_emcee,
        summarise,
        vectorized,
    )

    problem = _load(args.spec)
    if problem is None:
        return 2
    if problem.model.__class__.__name__ == "VoxelImages":
        print("pmastro: error: sampling a voxel grid is not supported (use pmastro fit)",
              file=sys.stderr)
        return 2
    out = Path(args.outdir)
    out.mkdir(parents=True, exist_ok=True)
    space, sm = problem.space, problem.sampler
    chain_path = out / "chain.h5"
    if args.resume and not chain_path.exists():
        print(f"pmastro: error: --resume: {chain_path} does not exist", file=sys.stderr)
        return 2
    lp = make_log_prob(problem.model, space, problem.data, problem.noise, problem.mask)
    f = vectorized(lp)
    p0 = None
    if not args.resume and sm.get("start", "fit") == "init":
        rng = np.random.default_rng(sm["seed"])
        p0 = initial_ball(space.initial(), np.full(space.ndim, sm["init_scale"]),
                          sm["walkers"], space, rng)
    elif not args.resume:
        print(f"sample: {problem.name}: Levenberg-Marquardt start ...", flush=True)
        res = fit_lm(problem.model, space, problem.data, problem.noise, mask=problem.mask)
        rng = np.random.default_rng(sm["seed"])
        err = res.stderr if res.stderr is not None else np.full(space.ndim, 1e-3)
        err = np.where(np.isfinite(err), err, 1e-3)
        p0 = initial_ball(res.theta, sm["init_scale"] * err, sm["walkers"], space, rng)
        write_json(out / "start.json", {"theta": res.theta, "stderr": err,
                                        "result": res.result})
    print(f"sample: {sm['walkers']} walkers x {sm['steps']} steps, {space.ndim} parameters",
          flush=True)

    def report(i):
        print(f"sample: iteration {i}", flush=True)

    t0 = time.perf_counter()
    try:
        sampler, backend, info = run_emcee(f, space.ndim, nwalkers=sm["walkers"],
                                           nsteps=sm["steps"], backend_path=chain_path,
                                           seed=sm["seed"], p0=p0, resume=args.resume,
                                           progress=not args.no_progress, report=report,
                                           report_every=sm["report_every"])
    except ValueError as e:
        print(f"pmastro: error: {e}", file=sys.stderr)
        return 2
    dt = time.perf_counter() - t0
    if info.interrupted:
        print(f"sample: stopped by {info.interrupted} after {info.iterations} stored "
              f"iterations (chain flushed to {chain_path}); continue with --resume",
              flush=True)
        return EXIT_INTERRUPTED
    chain = backend.get_chain()
    summary = {"spec": problem.path, "name": problem.name, "walkers": sm["walkers"],
               "iterations": int(backend.iteration), "seconds_this_run": dt,
               "acceptance": float(np.mean(backend.accepted / backend.iteration))}
    try:
        tau, ok = check_converged(chain, force=args.force)
    except ChainTooShort as e:
        summary.update({"converged": False, "error": str(e)})
        write_json(out / "summary.json", summary)
        print(f"sample: {e}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    summary["tau"] = dict(zip(space.labels, tau.tolist(), strict=True))
    summary["converged"] = ok
    if not ok:
        summary["warning"] = (f"FORCED summary of a chain shorter than 50 tau "
                              f"({chain.shape[0]} steps, max tau {np.max(tau):.1f}): "
                              "intervals are not reliable")
        print(f"sample: warning: {summary['warning']}", file=sys.stderr)
    discard = int(np.ceil(2 * np.max(tau)))
    thin = max(1, int(np.max(tau) / 2))
    flat = backend.get_chain(discard=discard, thin=thin, flat=True)
    summary.update({"discard": discard, "thin": thin, "n_samples": int(flat.shape[0]),
                    "ess": float(flat.shape[0] * thin / np.max(tau))})
    summary["parameters"] = summarise(flat, space.labels)
    # batches of samples: memory ~ batch x one model volume
    mint = jax.jit(lambda ths: jax.lax.map(
        lambda th: problem.model.mass_integral(space.unpack(th)), ths, batch_size=64))
    I = np.asarray(mint(jnp.asarray(flat)))
    summary["mass_integral_world"] = summarise(I[:, None], ["mass"])["mass"]
    truths = None
    if problem.truth is not None:
        truths = space.pack(problem.truth)
        summary["truth"] = dict(zip(space.labels, truths.tolist(), strict=True))
        tp = {k: jnp.asarray(v) for k, v in problem.truth.items()}
        summary["mass_integral_world"]["truth"] = float(problem.model.mass_integral(tp))
    # physical mass: MAP-calibrated, with distance and filling-factor priors
    best = flat[np.argmax(backend.get_log_prob(discard=discard, thin=thin, flat=True))]
    params = {k: np.asarray(v) for k, v in space.unpack(jnp.asarray(best)).items()}
    mm = mass_model(problem, _nebula_image(problem, params))
    if mm is not None:
        minfo, mass = mm
        rng = np.random.default_rng(sm["seed"] + 1)
        D = minfo["distance_pc"] + minfo["distance_sigma_pc"] * rng.standard_normal(I.size)
        D = np.abs(D)
        lo, hi = minfo["filling_factor"]
        ff = rng.uniform(lo, hi, I.size) if hi > lo else np.full(I.size, lo)
        M = mass(I, ff, D)
        summary["mass_msun"] = summarise(M[:, None], ["mass"])["mass"]
        summary["mass_msun"]["assumptions"] = minfo
        _corner(out / "mass_corner.png", np.stack([I, D, ff, M], 1),
                ["I_world", "D [pc]", "f", "M [Msun]"])
        from ..io import atomic_save_npy

        atomic_save_npy(out / "mass_samples.npy", M)
    _corner(out / "corner.png", flat, space.labels, truths)
    write_json(out / "summary.json", summary)
    print(f"sample: done, {flat.shape[0]} samples, max tau {np.max(tau):.1f}; wrote "
          f"{out}/summary.json", flush=True)
    return 0
