"""Reading and validating inference/*.toml: data, model, parameters, noise, solver, sampler.

Every problem is reported as a :class:`pmastro.spec.SpecError` naming the file and the key.
Eager NumPy / astropy; nothing here is traced.
"""

from __future__ import annotations

import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ..spec import SpecError, _take
from . import _models as M
from ._fit import Noise
from ._params import Parameter, ParamSpace, Prior

MODEL_TYPES = ("spherical_shell", "ellipsoidal_shell", "bipolar", "bipolar_barrel",
               "gaussian_mixture", "axisymmetric", "voxel")


@dataclass
class Problem:
    path: str
    name: str
    model: object  # params -> image (or images)
    space: ParamSpace
    data: np.ndarray
    noise: Noise
    mask: np.ndarray | None
    fit: dict
    sampler: dict
    mass: dict
    header: object = None  # astropy Header of the data (WCS kept) or None
    truth: dict | None = None  # synthetic truth (params dict, numpy)
    truth_density: np.ndarray | None = None  # voxel truth
    band: str = ""
    extra: dict = field(default_factory=dict)


class _Ctx:
    def __init__(self, path: Path):
        self.path = str(path)
        self.base = path.parent

    def err(self, key, problem):
        return SpecError(f"{self.path}: {key}: {problem}")

    def take(self, table, where, allowed):
        return _take(self, table, where, allowed)

    def number(self, d, key, where, default=None, *, positive=False, integer=False):
        v = d.get(key, default)
        if v is None:
            return None
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        if integer:
            ok = ok and isinstance(v, int)
        if not ok or not np.isfinite(v) or (positive and v <= 0):
            kind = "an integer" if integer else "a number"
            raise self.err(f"{where}.{key}", f"{v!r} is not allowed: must be {kind}"
                           + (" > 0" if positive else ""))
        return v

    def file(self, v, where):
        if not isinstance(v, str):
            raise self.err(where, f"must be a file path, got {v!r}")
        p = Path(v).expanduser()
        p = p if p.is_absolute() else (self.base / p)
        p = p.resolve()
        if not p.exists():
            raise self.err(where, f"file not found: {p}")
        return p


def read_fits(path: Path, hdu=0):
    """Image (float64, native byte order) and header of one HDU; astropy warnings on
    non-standard headers are turned into a note (not an error) and the WCS is kept."""
    from astropy.io import fits
    from astropy.utils.exceptions import AstropyWarning

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AstropyWarning)  # FITSFixedWarning & co
            # our own handle: astropy leaves its file unclosed when a corrupted file fails
            # half-way through opening (a ResourceWarning at garbage collection)
            with open(path, "rb") as fh, fits.open(fh, memmap=False) as hd:
                h = hd[hdu]
                if h.data is None:
                    raise ValueError(f"HDU {hdu} holds no image data")
                data = np.array(h.data, dtype=np.float64)
                header = h.header.copy()
    except FileNotFoundError:
        raise
    except Exception as e:  # noqa: BLE001 - astropy raises many types on corrupted files
        raise ValueError(f"{path}: not a readable FITS image: {type(e).__name__}: {e}") from None
    return data, header


def wcs_of(header):
    from astropy.utils.exceptions import AstropyWarning
    from astropy.wcs import WCS

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AstropyWarning)
        return WCS(header)


def _read_image(ctx, path, where, hdu=0):
    if path.suffix == ".npy":
        return np.load(path, allow_pickle=False).astype(float), None
    try:
        return read_fits(path, hdu)
    except (OSError, IndexError, ValueError, TypeError) as e:
        raise ctx.err(where, f"cannot read {path} as FITS: {e}") from None


def _bin(a, k):
    H, W = (a.shape[0] // k) * k, (a.shape[1] // k) * k
    return a[:H, :W].reshape(H // k, k, W // k, k).mean(axis=(1, 3))


def _crop_bin_header(header, crop, k):
    """Header with the WCS moved for a crop (y0, x0) and a k x k binning."""
    if header is None:
        return None
    w = wcs_of(header)
    if crop is not None:
        w = w[crop[0]:crop[1], crop[2]:crop[3]]
    if k > 1:
        w = w[::k, ::k]
    h = header.copy()
    with warnings.catch_warnings():
        from astropy.utils.exceptions import AstropyWarning

        warnings.simplefilter("ignore", AstropyWarning)
        h.update(w.to_header())
    return h


def _model(ctx, d):
    t = d.get("type")
    if t not in MODEL_TYPES:
        raise ctx.err("model.type", f"{t!r}; allowed: {list(MODEL_TYPES)}")
    common = {"type": True, "emission_power": False, "emissivity": False, "dust_kappa": False}
    if t == "voxel":
        d = ctx.take(d, "model", {**common, "n": True, "half": False, "views": False})
        n = ctx.number(d, "n", "model", integer=True, positive=True)
        views = tuple(d.get("views", M.AXIS_VIEWS))
        if not views or any(v not in M.AXIS_VIEWS for v in views):
            raise ctx.err("model.views", f"{list(views)}; allowed: a non-empty subset of "
                          f"{list(M.AXIS_VIEWS)}")
        power = d.get("emission_power", 2)
        if power not in (1, 2):
            raise ctx.err("model.emission_power", f"{power!r}; allowed: 1 or 2")
        return M.VoxelImages(n, float(d.get("half", 1.0)), views,
                             float(ctx.number(d, "emissivity", "model", 1.0, positive=True)),
                             power, ctx.number(d, "dust_kappa", "model", positive=True))
    extra = {"k": False} if t == "gaussian_mixture" else {}
    if t == "spherical_shell":
        extra = {"profile_nodes": False}
    if t == "axisymmetric":
        extra = {"nr": True, "ny": True, "r_max": True, "y_max": True}
    d = ctx.take(d, "model", {**common, **extra, "height": True, "width": True, "nz": True,
                              "extent": True, "depth": True, "psf_sigma_px": False})
    view = M.View(*(ctx.number(d, k, "model", integer=True, positive=True)
                    for k in ("height", "width", "nz")),
                  float(ctx.number(d, "extent", "model", positive=True)),
                  float(ctx.number(d, "depth", "model", positive=True)))
    if t == "gaussian_mixture":
        dens = M.GaussianMixtureDensity(ctx.number(d, "k", "model", 3, integer=True,
                                                   positive=True))
    elif t == "axisymmetric":
        dens = M.AxisymmetricDensity(*(ctx.number(d, k, "model", integer=True, positive=True)
                                       for k in ("nr", "ny")),
                                     *(float(ctx.number(d, k, "model", positive=True))
                                       for k in ("r_max", "y_max")))
    else:
        dens = M.DENSITIES[t]()
    power = d.get("emission_power", 2)
    if power not in (1, 2):
        raise ctx.err("model.emission_power", f"{power!r}; allowed: 1 or 2")
    psf = ctx.number(d, "psf_sigma_px", "model", positive=True)
    if "profile_nodes" in d:  # spherical symmetry: a 1-D impact-parameter profile, interpolated
        nb = ctx.number(d, "profile_nodes", "model", integer=True, positive=True)
        if nb < 2:
            raise ctx.err("model.profile_nodes", f"{nb}; allowed: an integer >= 2")
        return M.RadialEmissionImage(
            dens, view, float(ctx.number(d, "emissivity", "model", 1.0, positive=True)), power,
            ctx.number(d, "dust_kappa", "model", positive=True),
            None if psf is None else float(psf), nb)
    return M.EmissionImage(dens, view, float(ctx.number(d, "emissivity", "model", 1.0,
                                                        positive=True)),
                           power, ctx.number(d, "dust_kappa", "model", positive=True),
                           None if psf is None else float(psf))


def _params(ctx, table, shapes):
    if not isinstance(table, dict):
        raise ctx.err("params", "must be a table of parameters")
    for name in table:
        if name not in shapes:
            raise ctx.err(f"params.{name}", f"unknown parameter; allowed: {sorted(shapes)}")
    out = {}
    for name, shape in shapes.items():
        where = f"params.{name}"
        if name not in table:
            raise ctx.err(where, "missing: every model parameter needs an init (or a fixed "
                          "value)")
        p = table[name]
        if not isinstance(p, dict):
            p = {"fixed": p}
        p = ctx.take(p, where, {"init": False, "fixed": False, "bounds": False, "prior": False})
        if ("init" in p) == ("fixed" in p):
            raise ctx.err(where, "give exactly one of init = (free) or fixed = (value)")
        free = "init" in p
        value = p["init"] if free else p["fixed"]
        try:
            value = np.broadcast_to(np.asarray(value, float), shape)
        except (ValueError, TypeError):
            raise ctx.err(f"{where}.{'init' if free else 'fixed'}",
                          f"{value!r} does not fit the parameter's shape {shape}") from None
        lo, hi = -np.inf, np.inf
        if "bounds" in p:
            b = p["bounds"]
            if not (isinstance(b, list) and len(b) == 2
                    and all(isinstance(x, (int, float)) for x in b)):
                raise ctx.err(f"{where}.bounds", f"{b!r}; allowed: [lower, upper]")
            lo, hi = float(b[0]), float(b[1])
            if not lo < hi:
                raise ctx.err(f"{where}.bounds", f"[{lo}, {hi}] is inverted or empty; "
                              "allowed: lower < upper")
        elif free:
            raise ctx.err(f"{where}.bounds", "missing: a free parameter needs bounds (its "
                          "uniform prior support)")
        if free and (np.any(value <= lo) or np.any(value >= hi)):
            raise ctx.err(f"{where}.init", f"{p['init']!r} lies outside bounds [{lo}, {hi}]")
        prior = Prior()
        if "prior" in p:
            pr = ctx.take(p["prior"], f"{where}.prior", {"type": True, "mu": False,
                                                          "sigma": False})
            if pr["type"] == "uniform":
                prior = Prior()
            elif pr["type"] == "normal":
                mu = ctx.number(pr, "mu", f"{where}.prior")
                sg = ctx.number(pr, "sigma", f"{where}.prior", positive=True)
                if mu is None or sg is None:
                    raise ctx.err(f"{where}.prior", "a normal prior needs mu and sigma")
                prior = Prior("normal", float(mu), float(sg))
            else:
                raise ctx.err(f"{where}.prior.type", f"{pr['type']!r}; allowed: 'uniform', "
                              "'normal'")
        out[name] = Parameter(value, lo, hi, free, prior)
    return ParamSpace(shapes, out)


def _synthetic(ctx, d, model, space, shapes):
    d = ctx.take(d, "data.synthetic", {"seed": True, "sigma": False, "relative_sigma": False,
                                       "truth": False, "density": False, "density_scale": False,
                                       "profile": False})
    seed = ctx.number(d, "seed", "data.synthetic", integer=True)
    if ("sigma" in d) == ("relative_sigma" in d):
        raise ctx.err("data.synthetic.sigma", "give exactly one of sigma (image units) or "
                      "relative_sigma (x the brightest clean pixel)")
    sigma = ctx.number(d, "sigma", "data.synthetic", positive=True)
    rel = ctx.number(d, "relative_sigma", "data.synthetic", positive=True)
    rng = np.random.default_rng(seed)
    truth_density = None
    if isinstance(model, M.VoxelImages):
        if "density" not in d:
            raise ctx.err("data.synthetic.density", "missing: a voxel problem needs a truth "
                          "density (.npy, [z, y, x])")
        arr = np.load(ctx.file(d["density"], "data.synthetic.density"), allow_pickle=False)
        arr = np.asarray(arr, float) * float(d.get("density_scale", 1.0))
        if arr.ndim != 3 or len(set(arr.shape)) != 1:
            raise ctx.err("data.synthetic.density", f"shape {arr.shape}; allowed: a cube")
        k = arr.shape[0] // model.n
        if k * model.n != arr.shape[0]:
            raise ctx.err("data.synthetic.density", f"size {arr.shape[0]} is not a multiple "
                          f"of model.n = {model.n}")
        if k > 1:
            arr = arr.reshape(model.n, k, model.n, k, model.n, k).mean(axis=(1, 3, 5))
        truth_density = arr
        clean = np.asarray(model.images_of(jnp.asarray(arr)))
        truth = None
    elif isinstance(getattr(model, "density", None), M.AxisymmetricDensity) and "profile" in d:
        pr = ctx.take(d["profile"], "data.synthetic.profile", {"ring_radius": True,
                                                               "ring_width": True,
                                                               "polar_boost": False,
                                                               "floor": False})
        dn = model.density
        r = (np.arange(dn.nr) + 0.5) * dn.r_max / dn.nr
        y = (np.arange(dn.ny) + 0.5) * 2 * dn.y_max / dn.ny - dn.y_max
        rr = np.sqrt(r[None, :] ** 2 + y[:, None] ** 2)
        cos2 = y[:, None] ** 2 / np.maximum(rr, 1e-12) ** 2
        g = np.exp(-0.5 * ((rr - float(pr["ring_radius"])) / float(pr["ring_width"])) ** 2)
        g = g * (1 + float(pr.get("polar_boost", 0.0)) * cos2) + float(pr.get("floor", 1e-3))
        truth = {"log_n": np.log(g)}
        for n in shapes:
            if n != "log_n":
                truth[n] = space.params[n].value
        truth_density = g
        clean = np.asarray(model({k: jnp.asarray(v) for k, v in truth.items()}))
    else:
        t = d.get("truth", {})
        if not isinstance(t, dict):
            raise ctx.err("data.synthetic.truth", "must be a table {name = value}")
        for k in t:
            if k not in shapes:
                raise ctx.err(f"data.synthetic.truth.{k}", f"unknown parameter; allowed: "
                              f"{sorted(shapes)}")
        truth = {}
        for n in shapes:
            if n in t:
                truth[n] = np.broadcast_to(np.asarray(t[n], float), shapes[n])
            elif not space.params[n].free:
                truth[n] = space.params[n].value
            else:
                raise ctx.err(f"data.synthetic.truth.{n}", "missing (the free parameter's "
                              "true value)")
        clean = np.asarray(model({k: jnp.asarray(v) for k, v in truth.items()}))
    if sigma is None:
        sigma = float(rel * np.max(np.abs(clean)))
    data = clean + sigma * rng.standard_normal(clean.shape)
    return data, sigma, truth, truth_density


def load(path) -> Problem:
    """Read and validate an inference spec; loads (or generates) the data."""
    path = Path(path)
    ctx = _Ctx(path)
    if not path.exists():
        raise SpecError(f"{path}: spec file not found")
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML: {e}") from None
    raw = ctx.take(raw, "(top level)", {"name": False, "data": True, "model": True,
                                        "params": True, "noise": False, "fit": False,
                                        "sampler": False, "mass": False})
    if not isinstance(raw["model"], dict):
        raise ctx.err("model", "must be a table")
    model = _model(ctx, raw["model"])
    shapes = model.shapes
    space = _params(ctx, raw["params"], shapes)

    dd = ctx.take(raw["data"], "data", {"file": False, "band": False, "hdu": False,
                                        "crop": False, "bin": False, "mask": False,
                                        "star_mask": False, "scale": False, "synthetic": False})
    header = None
    truth = truth_density = None
    noise_sigma = None
    band = str(dd.get("band", ""))
    if "synthetic" in dd:
        if "file" in dd:
            raise ctx.err("data", "give data.file or [data.synthetic], not both")
        data, noise_sigma, truth, truth_density = _synthetic(ctx, dd["synthetic"], model,
                                                             space, shapes)
    elif "file" in dd:
        fpath = ctx.file(dd["file"], "data.file")
        data, header = _read_image(ctx, fpath, "data.file",
                                   ctx.number(dd, "hdu", "data", 0, integer=True))
        if data.ndim != 2:
            raise ctx.err("data.file", f"image has shape {data.shape}; allowed: 2-D")
    else:
        raise ctx.err("data.file", "missing: give data.file (FITS) or [data.synthetic]")

    crop = dd.get("crop")
    k = ctx.number(dd, "bin", "data", 1, integer=True, positive=True)
    mask = None
    if "mask" in dd:
        mask, _ = _read_image(ctx, ctx.file(dd["mask"], "data.mask"), "data.mask")
        mask = mask != 0
        if mask.shape != data.shape:
            raise ctx.err("data.mask", f"mask shape {mask.shape} does not match the image "
                          f"shape {data.shape}")
    if "star_mask" in dd:
        sm = ctx.take(dd["star_mask"], "data.star_mask", {"file": True, "nsigma": False,
                                                          "dilate": False})
        cont, _ = _read_image(ctx, ctx.file(sm["file"], "data.star_mask.file"),
                              "data.star_mask.file")
        if cont.shape != data.shape:
            raise ctx.err("data.star_mask.file", f"shape {cont.shape} does not match the "
                          f"image shape {data.shape}")
        med = np.nanmedian(cont)
        mad = 1.4826 * np.nanmedian(np.abs(cont - med))
        stars = cont > med + float(sm.get("nsigma", 5.0)) * mad
        r = int(sm.get("dilate", 2))
        from scipy.ndimage import binary_dilation

        stars = binary_dilation(stars, iterations=r) if r > 0 else stars
        mask = ~stars if mask is None else (mask & ~stars)
    finite = np.isfinite(data)
    if not finite.all():
        mask = finite if mask is None else (mask & finite)
        data = np.where(finite, data, 0.0)
    if crop is not None:
        if not (isinstance(crop, list) and len(crop) == 4 and all(isinstance(c, int)
                                                                  for c in crop)):
            raise ctx.err("data.crop", f"{crop!r}; allowed: [row0, row1, col0, col1]")
        data = data[crop[0]:crop[1], crop[2]:crop[3]]
        mask = None if mask is None else mask[crop[0]:crop[1], crop[2]:crop[3]]
    if k > 1:
        header = _crop_bin_header(header, crop, k)
        data = _bin(data, k)
        mask = None if mask is None else _bin(mask.astype(float), k) > 0.999
    elif crop is not None:
        header = _crop_bin_header(header, crop, 1)
    scale = float(ctx.number(dd, "scale", "data", 1.0, positive=True))
    data = data * scale
    if isinstance(model, M.VoxelImages):
        expect = (len(model.views), model.n, model.n)
    else:
        expect = (model.view.height, model.view.width)
    if data.shape != tuple(expect):
        raise ctx.err("data", f"image shape {data.shape} (after crop/bin) does not match the "
                      f"model's (height, width) = {tuple(expect)}")

    nd = ctx.take(raw.get("noise", {}), "noise", {"model": False, "sigma": False,
                                                  "gain": False})
    kind = nd.get("model", "gaussian")
    if kind not in ("gaussian", "poisson"):
        raise ctx.err("noise.model", f"{kind!r}; allowed: 'gaussian', 'poisson'")
    sig = nd.get("sigma", noise_sigma if noise_sigma is not None else "auto")
    if sig == "auto":
        use = np.ones(data.shape, bool) if mask is None else mask
        border = np.zeros(data.shape[-2:], bool)
        b = max(1, data.shape[-1] // 10)
        border[:b], border[-b:], border[:, :b], border[:, -b:] = True, True, True, True
        vals = data[..., border & use] if data.ndim == 2 else data[..., border]
        sig = float(1.4826 * np.median(np.abs(vals - np.median(vals))))
        if not sig > 0:
            raise ctx.err("noise.sigma", "'auto' found no scatter in the border pixels "
                          "(constant or masked border); give sigma explicitly")
    elif not isinstance(sig, (int, float)) or sig <= 0:
        raise ctx.err("noise.sigma", f"{sig!r}; allowed: a number > 0 or 'auto'")
    gain = ctx.number(nd, "gain", "noise", 1.0, positive=True)
    noise = Noise(kind, float(sig), float(gain))

    fit = ctx.take(raw.get("fit", {}), "fit", {"solver": False, "max_steps": False,
                                               "rtol": False, "atol": False,
                                               "regularisation": False, "weight": False,
                                               "init": False})
    if fit.get("init", "constant") not in ("constant", "shell"):
        raise ctx.err("fit.init", f"{fit['init']!r}; allowed: 'constant' (params.log_n.init) "
                      "or 'shell' (voxel grids: start from, and regularise towards, a fitted "
                      "spherical shell)")
    solvers = ("levenberg_marquardt", "lbfgs", "nonlinear_cg")
    fit.setdefault("solver", "lbfgs" if isinstance(model, M.VoxelImages) else
                   "levenberg_marquardt")
    if fit["solver"] not in solvers:
        raise ctx.err("fit.solver", f"{fit['solver']!r}; allowed: {list(solvers)}")
    if fit.get("regularisation", "none") not in ("none", "smoothness", "tv"):
        raise ctx.err("fit.regularisation", f"{fit['regularisation']!r}; allowed: 'none', "
                      "'smoothness', 'tv'")
    for key in ("max_steps",):
        ctx.number(fit, key, "fit", integer=True, positive=True)
    for key in ("rtol", "atol", "weight"):
        ctx.number(fit, key, "fit", positive=key != "weight")

    sm = ctx.take(raw.get("sampler", {}), "sampler", {"walkers": False, "steps": False,
                                                      "seed": False, "init_scale": False,
                                                      "report_every": False, "discard": False,
                                                      "thin": False, "start": False})
    if sm.get("start", "fit") not in ("fit", "init"):
        raise ctx.err("sampler.start", f"{sm['start']!r}; allowed: 'fit' (a ball of "
                      "init_scale x the LM standard errors about the LM optimum) or 'init' (a "
                      "ball of absolute radius init_scale about the params' init values)")
    ndim = space.ndim
    walkers = ctx.number(sm, "walkers", "sampler", max(2 * ndim, 16), integer=True,
                         positive=True)
    if walkers < 2 * ndim:
        raise ctx.err("sampler.walkers", f"{walkers} is not allowed: must be >= 2 x the "
                      f"{ndim} free parameters = {2 * ndim}")
    sm["walkers"] = walkers
    sm["steps"] = ctx.number(sm, "steps", "sampler", 2000, integer=True, positive=True)
    sm["seed"] = ctx.number(sm, "seed", "sampler", 0, integer=True)
    sm["init_scale"] = float(ctx.number(sm, "init_scale", "sampler", 0.1, positive=True))
    sm["report_every"] = ctx.number(sm, "report_every", "sampler", 50, integer=True,
                                    positive=True)
    ms = ctx.take(raw.get("mass", {}), "mass", {"distance_pc": False, "distance_sigma_pc": False,
                                                "pixel_scale_arcsec": False,
                                                "filling_factor": False, "temperature_k": False,
                                                "assumed_flux_w_m2": False, "mu": False,
                                                "x_e": False, "note": False})
    for key in ("distance_pc", "distance_sigma_pc", "pixel_scale_arcsec", "temperature_k",
                "assumed_flux_w_m2", "mu", "x_e"):
        ctx.number(ms, key, "mass", positive=True)
    ff = ms.get("filling_factor", 1.0)
    ffl = [ff, ff] if isinstance(ff, (int, float)) else ff
    if not (isinstance(ffl, list) and len(ffl) == 2 and 0 < ffl[0] <= ffl[1] <= 1):
        raise ctx.err("mass.filling_factor", f"{ff!r}; allowed: a number in (0, 1] or "
                      "[lower, upper] with 0 < lower <= upper <= 1")
    ms["filling_factor"] = [float(ffl[0]), float(ffl[1])]
    name = raw.get("name", path.stem)
    return Problem(str(path), str(name), model, space, data, noise, mask, fit, sm, ms, header,
                   truth, truth_density, band)
