"""Scene specs (TOML) -> Scene, Camera, Integrator, render settings.

Format (every key is checked; unknown keys are errors)::

    [scene]
    wavelengths_nm = [550.0]          # the spectral axis; coefficients may be scalars (grey)
    length_unit = "1"                 # label of world length ("1", "m", "km", "au", "pc", "ly")

    [[media]]                         # one or more; several are summed
    type = "grid"                     # grid | homogeneous | particles | spherical_shell |
                                      # ellipsoidal_shell | bipolar | earth_atmosphere
                                      # (pressure_hpa, aod_550, angstrom, aerosol_ssa,
                                      # aerosol_g, aerosol_scale_height, ...: pmastro.sky)
    density = "file.npy"              # grid: [z, y, x] array, path relative to the spec
    bounds = [[-1, -1, -1], [1, 1, 1]]
    sigma_t = 8.0                     # extinction per unit density per unit length (or a list
                                      # per wavelength)
    albedo = 0.8                      # with phase: scattering; omit both for a pure absorber
    phase = { type = "hg", g = 0.6 }  # isotropic | rayleigh (depolarization) | hg (g) |
                                      # double_hg (g1, g2, w)
    emission = 1.0                    # emission per unit density [W m^-3 sr^-1 nm^-1]
    emission_power = 1                # emission ~ density^power (2 for recombination lines)

    [[lights]]                        # point (position, intensity) | directional (to_sun,
    type = "point"                    # irradiance | "solar") | environment (radiance) |
                                      # sun (zenith_deg, azimuth_deg; ASTM G173 irradiance)

    [surface]                         # optional: plane (point, normal, albedo),
    type = "plane"                    # sphere (center, radius, albedo), planet (albedo)

    [camera]                          # perspective (origin, target, up, fov_deg) |
    type = "perspective"              # orthographic (origin, target, up, extent) |
    width = 128                       # fisheye (origin, zenith, north, fov_deg)
    height = 128

    [render]
    method = "single-scattering"      # | "path-tracing" | "emission-absorption" |
                                      # "single-scattering-mc" | "auto"
    tolerance = 1e-2                  # auto: relative L2 error budget of the image
    orders = "all"                    # auto: "all" scattering orders, or 1 (single only)
    spp = 16                          # samples per pixel (deterministic: a stratified grid)
    seed = 0
    steps = 128                       # quadrature nodes per camera ray (deterministic methods)
    shadow_steps = 64
    sampling = "uniform"              # | "equiangular" (one point light) | "adaptive"
    shadow = "march"                  # | "gauss_legendre" (smooth media: atmospheres)
    light_cache = "auto"              # shadow-transmittance volume: "auto" (64^3 for
                                      # heterogeneous non-atmospheric media), N, or "none"
    max_bounces = 64                  # path tracing
    nee = "vertex"                    # path tracing: | "segment" (along flights: a star
                                      # inside the gas; PathTracer's docstring)
    passes = 1                        # progressive passes (Monte Carlo)

Errors name the file, the key and the problem (:class:`SpecError`, a ValueError).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import lights as L
from . import media as M
from . import phase as P
from . import surfaces as S
from ._checks import host_numeric
from .camera import Fisheye, Orthographic, Perspective
from .integrators import EmissionAbsorption, PathTracer, SingleScattering, SingleScatteringMC
from .scene import Scene
from .transmittance import GaussLegendre, RayMarching


class SpecError(ValueError):
    """A malformed spec: the message names the file, the key and the problem."""


LENGTH_UNITS = {"1": None, "m": 1.0, "km": 1e3, "au": 1.495978707e11, "pc": 3.0856775814913673e16,
                "ly": 9.4607304725808e15}


@dataclass
class RenderJob:
    scene: Scene
    camera: object
    integrator: object
    spp: int
    seed: int
    passes: int
    method: str
    length_unit: str
    source: str
    tolerance: float | None = None
    orders: object = "all"


class _Ctx:
    def __init__(self, path: str, base: Path):
        self.path = path
        self.base = base

    def err(self, key: str, problem: str) -> SpecError:
        return SpecError(f"{self.path}: {key}: {problem}")


def _take(ctx, table: dict, where: str, allowed: dict):
    """Check ``table`` against ``allowed`` {key: required?}; returns a copy."""
    if not isinstance(table, dict):
        raise ctx.err(where, f"must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ctx.err(f"{where}.{unknown[0]}", f"unknown key; allowed: {sorted(allowed)}")
    missing = [k for k, req in allowed.items() if req and k not in table]
    if missing:
        raise ctx.err(f"{where}.{missing[0]}", "missing (required)")
    return dict(table)


def _radians(ctx, where, d):
    """``orientation_deg`` (default 0, 0, 0) in radians, refused by name if not numeric."""
    key = f"{where}.orientation_deg"
    try:
        a = host_numeric(key, d.get("orientation_deg", (0.0, 0.0, 0.0)))
    except TypeError as e:
        raise ctx.err(key, str(e)) from None
    return np.radians(a.astype(np.float64))


def _build(ctx, where, fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except SpecError:
        raise
    except (ValueError, TypeError) as e:
        raise ctx.err(where, str(e)) from None


def _phase(ctx, where, spec):
    if spec is None:
        return None
    if isinstance(spec, str):
        spec = {"type": spec}
    t = spec.get("type") if isinstance(spec, dict) else None
    kinds = {"isotropic": ({"type": True}, lambda d: P.Isotropic()),
             "rayleigh": ({"type": True, "depolarization": False},
                          lambda d: P.Rayleigh(d.get("depolarization", 0.0))),
             "hg": ({"type": True, "g": True}, lambda d: P.HenyeyGreenstein(d["g"])),
             "double_hg": ({"type": True, "g1": True, "g2": True, "w": True},
                           lambda d: P.DoubleHG(d["g1"], d["g2"], d["w"]))}
    if t not in kinds:
        raise ctx.err(f"{where}.type", f"unknown phase function {t!r}; allowed: {sorted(kinds)}")
    allowed, make = kinds[t]
    d = _take(ctx, spec, where, allowed)
    return _build(ctx, where, make, d)


_COEFF = {"sigma_t": False, "albedo": False, "phase": False, "emission": False,
          "emission_power": False}


def _species_kwargs(ctx, where, d):
    kw = {}
    if "sigma_t" in d:
        kw["sigma_t"] = d["sigma_t"]
    if "albedo" in d:
        kw["albedo"] = d["albedo"]
    if "phase" in d:
        kw["phase"] = _phase(ctx, f"{where}.phase", d["phase"])
    if "emission" in d:
        kw["emission"] = d["emission"]
    power = d.get("emission_power", 1)
    return kw, power


def _with_power(ctx, where, medium, power):
    if power == 1:
        return medium
    if power not in (1, 2):
        raise ctx.err(f"{where}.emission_power", f"{power!r}; allowed: 1 or 2")
    import equinox as eqx

    from .optics import Species

    sp = tuple(Species(s.cross_section, s.albedo, s.phase, s.emission, emission_power=power)
               for s in medium.species)
    return eqx.tree_at(lambda m: m.species, medium, sp)


def _medium(ctx, i, spec):
    where = f"media[{i}]"
    if not isinstance(spec, dict) or "type" not in spec:
        raise ctx.err(f"{where}.type", "missing (required)")
    t = spec["type"]
    common = {"type": True, **_COEFF}
    if t == "grid":
        d = _take(ctx, spec, where, {**common, "density": True, "bounds": True,
                                     "majorant_block": False, "density_scale": False})
        f = d["density"]
        if not isinstance(f, str):
            raise ctx.err(f"{where}.density", "must be a path to a .npy file")
        path = (ctx.base / f).resolve()
        if not path.exists():
            raise ctx.err(f"{where}.density", f"file not found: {path}")
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - any unreadable file
            raise ctx.err(f"{where}.density", f"cannot read {path}: {e}") from None
        arr = arr * float(d.get("density_scale", 1.0))
        kw, power = _species_kwargs(ctx, where, d)
        m = _build(ctx, where, M.Grid, arr, d["bounds"],
                   majorant_block=d.get("majorant_block", 8), **kw)
    elif t == "homogeneous":
        d = _take(ctx, spec, where, {**common, "bounds": False})
        kw, power = _species_kwargs(ctx, where, d)
        m = _build(ctx, where, M.Homogeneous, bounds=d.get("bounds"), **kw)
    elif t == "particles":
        d = _take(ctx, spec, where, {**common, "positions": False, "widths": False,
                                     "weights": False, "file": False, "bounds": False})
        if "file" in d:
            path = (ctx.base / d["file"]).resolve()
            try:
                z = np.load(path, allow_pickle=False)
                pos, wid, wts = z["positions"], z["widths"], z["weights"]
            except Exception as e:  # noqa: BLE001
                raise ctx.err(f"{where}.file", f"cannot read positions/widths/weights from "
                              f"{path}: {e}") from None
        else:
            for k in ("positions", "widths", "weights"):
                if k not in d:
                    raise ctx.err(f"{where}.{k}", "missing (or give file = 'x.npz')")
            pos, wid, wts = d["positions"], d["widths"], d["weights"]
        kw, power = _species_kwargs(ctx, where, d)
        m = _build(ctx, where, M.Particles, pos, wid, wts, bounds=d.get("bounds"), **kw)
    elif t == "spherical_shell":
        d = _take(ctx, spec, where, {**common, "radius": True, "width": True, "peak": False,
                                     "center": False, "bounds": False})
        kw, power = _species_kwargs(ctx, where, d)
        m = _build(ctx, where, M.SphericalShell, d["radius"], d["width"], d.get("peak", 1.0),
                   center=d.get("center", (0.0, 0.0, 0.0)), bounds=d.get("bounds"), **kw)
    elif t == "ellipsoidal_shell":
        d = _take(ctx, spec, where, {**common, "semi_axes": True, "width": True, "peak": False,
                                     "center": False, "orientation_deg": False,
                                     "bounds": False})
        kw, power = _species_kwargs(ctx, where, d)
        m = _build(ctx, where, M.EllipsoidalShell, d["semi_axes"], d["width"],
                   d.get("peak", 1.0), center=d.get("center", (0.0, 0.0, 0.0)),
                   orientation=_radians(ctx, where, d),
                   bounds=d.get("bounds"), **kw)
    elif t == "bipolar":
        d = _take(ctx, spec, where, {**common, "waist_radius": True, "lobe_radius": True,
                                     "width": True, "peak": False, "sharpness": False,
                                     "center": False, "orientation_deg": False,
                                     "bounds": False})
        kw, power = _species_kwargs(ctx, where, d)
        m = _build(ctx, where, M.BipolarNebula, d["waist_radius"], d["lobe_radius"],
                   d["width"], d.get("peak", 1.0), sharpness=d.get("sharpness", 2.0),
                   center=d.get("center", (0.0, 0.0, 0.0)),
                   orientation=_radians(ctx, where, d),
                   bounds=d.get("bounds"), **kw)
    elif t == "earth_atmosphere":
        from .sky import earth_atmosphere

        keys = {"type": True, "pressure_hpa": False, "aod_550": False, "angstrom": False,
                "aerosol_ssa": False, "aerosol_g": False, "aerosol_scale_height": False,
                "rayleigh_scale_height": False, "top_altitude": False, "planet_radius": False}
        d = _take(ctx, spec, where, keys)
        d.pop("type")
        return _build(ctx, where, earth_atmosphere, ctx.wavelengths, **d)
    else:
        raise ctx.err(f"{where}.type", f"unknown medium type {t!r}; allowed: grid, "
                      "homogeneous, particles, spherical_shell, ellipsoidal_shell, bipolar, "
                      "earth_atmosphere")
    return _with_power(ctx, where, m, power)


def _light(ctx, i, spec, wavelengths):
    where = f"lights[{i}]"
    if not isinstance(spec, dict) or "type" not in spec:
        raise ctx.err(f"{where}.type", "missing (required)")
    t = spec["type"]
    if t == "point":
        d = _take(ctx, spec, where, {"type": True, "position": True, "intensity": True})
        return _build(ctx, where, L.PointLight, d["position"], d["intensity"])
    if t == "directional":
        d = _take(ctx, spec, where, {"type": True, "to_sun": True, "irradiance": True})
        irr = d["irradiance"]
        if irr == "solar":
            from .spectrum import solar_irradiance

            irr = _build(ctx, f"{where}.irradiance", solar_irradiance, wavelengths)
        return _build(ctx, where, L.DirectionalLight, d["to_sun"], irr)
    if t == "environment":
        d = _take(ctx, spec, where, {"type": True, "radiance": True})
        return _build(ctx, where, L.EnvironmentLight, d["radiance"])
    if t == "sun":
        from .sky import sun

        d = _take(ctx, spec, where, {"type": True, "zenith_deg": True, "azimuth_deg": False,
                                     "irradiance": False})
        irr = d.get("irradiance", "solar")
        return _build(ctx, where, sun, wavelengths, d["zenith_deg"], d.get("azimuth_deg", 0.0),
                      irradiance=None if irr == "solar" else irr)
    raise ctx.err(f"{where}.type", f"unknown light type {t!r}; allowed: directional, "
                  "environment, point, sun")


def _surface(ctx, spec):
    where = "surface"
    t = spec.get("type") if isinstance(spec, dict) else None
    if t == "plane":
        d = _take(ctx, spec, where, {"type": True, "point": False, "normal": False,
                                     "albedo": False})
        return _build(ctx, where, S.LambertianPlane, d.get("point", (0, 0, 0)),
                      d.get("normal", (0, 0, 1)), d.get("albedo", 0.3))
    if t == "planet":
        from .sky import EARTH_RADIUS

        d = _take(ctx, spec, where, {"type": True, "radius": False, "albedo": False})
        return _build(ctx, where, S.LambertianSphere, (0.0, 0.0, 0.0),
                      d.get("radius", EARTH_RADIUS), d.get("albedo", 0.1))
    if t == "sphere":
        d = _take(ctx, spec, where, {"type": True, "center": False, "radius": True,
                                     "albedo": False})
        return _build(ctx, where, S.LambertianSphere, d.get("center", (0, 0, 0)), d["radius"],
                      d.get("albedo", 0.3))
    raise ctx.err(f"{where}.type", f"unknown surface type {t!r}; allowed: plane, planet, sphere")


def _camera(ctx, spec):
    where = "camera"
    t = spec.get("type") if isinstance(spec, dict) else None
    size = {"width": False, "height": False}
    if t == "perspective":
        d = _take(ctx, spec, where, {"type": True, "origin": True, "target": True, "up": False,
                                     "fov_deg": False, **size})
        return _build(ctx, where, Perspective, d["origin"], d["target"], d.get("up", (0, 1, 0)),
                      d.get("fov_deg", 30.0), d.get("width", 128), d.get("height", 128))
    if t == "orthographic":
        d = _take(ctx, spec, where, {"type": True, "origin": True, "target": True, "up": False,
                                     "extent": True, **size})
        return _build(ctx, where, Orthographic, d["origin"], d["target"],
                      d.get("up", (0, 1, 0)), d["extent"], d.get("width", 128),
                      d.get("height", 128))
    if t == "fisheye":
        d = _take(ctx, spec, where, {"type": True, "origin": True, "zenith": False,
                                     "north": False, "fov_deg": False, **size})
        return _build(ctx, where, Fisheye, d["origin"], d.get("zenith", (0, 0, 1)),
                      d.get("north", (0, 1, 0)), d.get("fov_deg", 180.0), d.get("width", 128),
                      d.get("height", 128))
    raise ctx.err(f"{where}.type", f"unknown camera type {t!r}; allowed: fisheye, orthographic, "
                  "perspective")


METHODS = ("single-scattering", "path-tracing", "emission-absorption", "single-scattering-mc",
           "auto")


def _integer(ctx, key, v, lo=1):
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ctx.err(key, f"{v!r} must be an integer >= {lo}")
    return v


def _integrator(ctx, spec):
    where = "render"
    d = _take(ctx, spec, where, {"method": False, "spp": False, "seed": False, "steps": False,
                                 "shadow_steps": False, "sampling": False, "light_cache": False,
                                 "max_bounces": False, "passes": False, "shadow": False,
                                 "tolerance": False, "orders": False, "nee": False})
    method = d.get("method", "single-scattering")
    if method not in METHODS:
        raise ctx.err(f"{where}.method", f"unknown method {method!r}; allowed: {list(METHODS)}")
    if "nee" in d and method != "path-tracing":
        raise ctx.err(f"{where}.nee", "is only used with method = \"path-tracing\"")
    auto_keys = [k for k in ("tolerance", "orders") if k in d]
    if method != "auto" and auto_keys:
        raise ctx.err(f"{where}.{auto_keys[0]}", "is only used with method = \"auto\"")
    if method == "auto":
        from .auto import check_orders, check_tolerance

        other = [k for k in d if k not in ("method", "tolerance", "orders", "seed")]
        if other:
            raise ctx.err(f"{where}.{other[0]}", "is chosen by method = \"auto\"; give "
                          "tolerance (and orders) instead")
        tol = d.get("tolerance", 1e-2)
        try:
            tol = check_tolerance(tol)
        except ValueError as e:
            raise ctx.err(f"{where}.tolerance", str(e)) from None
        try:
            orders = check_orders(d.get("orders", "all"))
        except ValueError as e:
            raise ctx.err(f"{where}.orders", str(e)) from None
        seed = _integer(ctx, f"{where}.seed", d.get("seed", 0), 0)
        return None, 1, seed, 1, method, tol, orders
    steps = _integer(ctx, f"{where}.steps", d.get("steps", 128))
    if method == "single-scattering":
        lc = d.get("light_cache", "auto")
        if lc == "none":
            lc = None
        elif lc != "auto":
            lc = _integer(ctx, f"{where}.light_cache", lc, 2)
        ns = _integer(ctx, f"{where}.shadow_steps", d.get("shadow_steps", 64))
        kind = d.get("shadow", "march")
        if kind not in ("march", "gauss_legendre"):
            raise ctx.err(f"{where}.shadow", f"{kind!r}; allowed: 'march', 'gauss_legendre'")
        shadow = RayMarching(ns) if kind == "march" else GaussLegendre(ns)
        integ = _build(ctx, where, SingleScattering, steps, sampling=d.get("sampling", "uniform"),
                       shadow=shadow, light_cache=lc)
    elif method == "emission-absorption":
        integ = EmissionAbsorption(steps)
    elif method == "path-tracing":
        integ = _build(ctx, f"{where}.nee" if "nee" in d else where, PathTracer,
                       _integer(ctx, f"{where}.max_bounces", d.get("max_bounces", 64)),
                       nee=d.get("nee", "vertex"))
    else:
        integ = SingleScatteringMC()
    spp = _integer(ctx, f"{where}.spp", d.get("spp", 16))
    seed = _integer(ctx, f"{where}.seed", d.get("seed", 0), 0)
    passes = _integer(ctx, f"{where}.passes", d.get("passes", 1))
    return integ, spp, seed, passes, method, None, "all"


def parse(text: str, *, path: str = "<spec>", base: Path | None = None) -> RenderJob:
    ctx = _Ctx(path, base or Path.cwd())
    ctx.wavelengths = [550.0]
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML: {e}") from None
    top = _take(ctx, doc, "(top level)", {"scene": False, "media": False, "lights": False,
                                          "surface": False, "camera": True, "render": False})
    sc = _take(ctx, top.get("scene", {}), "scene", {"wavelengths_nm": False,
                                                    "length_unit": False})
    wl = sc.get("wavelengths_nm", [550.0])
    if not isinstance(wl, list) or not wl or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in wl):
        raise ctx.err("scene.wavelengths_nm", f"{wl!r} must be a non-empty list of numbers > 0")
    ctx.wavelengths = wl
    unit = sc.get("length_unit", "1")
    if unit not in LENGTH_UNITS:
        raise ctx.err("scene.length_unit", f"{unit!r}; allowed: {sorted(LENGTH_UNITS)}")
    med = top.get("media", [])
    if not isinstance(med, list):
        raise ctx.err("media", "must be an array of tables ([[media]])")
    media_list = [_medium(ctx, i, m) for i, m in enumerate(med)]
    li = top.get("lights", [])
    if not isinstance(li, list):
        raise ctx.err("lights", "must be an array of tables ([[lights]])")
    lights = [_light(ctx, i, x, wl) for i, x in enumerate(li)]
    surface = _surface(ctx, top["surface"]) if "surface" in top else None
    camera = _camera(ctx, top["camera"])
    integ, spp, seed, passes, method, tol, orders = _integrator(ctx, top.get("render", {}))
    scene = _build(ctx, "scene", Scene, media_list, lights, surface, wl)
    try:
        if integ is not None:
            integ.check(scene)
    except TypeError as e:
        raise ctx.err("render.method", str(e)) from None
    return RenderJob(scene, camera, integ, spp, seed, passes, method, unit, path, tol, orders)


def load(path) -> RenderJob:
    p = Path(path)
    if not p.exists():
        raise SpecError(f"{p}: file not found")
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise SpecError(f"{p}: cannot read: {e}") from None
    return parse(text, path=str(p), base=p.parent)


DEFAULT_SPEC = """
# Built-in default: a reflection nebula (Gaussian shell, dust with HG g = 0.6) lit by its
# central star, at three wavelengths, seen by a pinhole camera.
[scene]
wavelengths_nm = [450.0, 550.0, 650.0]
[[media]]
type = "spherical_shell"
radius = 0.6
width = 0.08
peak = 1.0
sigma_t = [6.0, 5.0, 4.2]
albedo = 0.8
phase = { type = "hg", g = 0.6 }
bounds = [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]
[[lights]]
type = "point"
position = [0.0, 0.0, 0.0]
intensity = [12.0, 10.0, 8.0]
[camera]
type = "perspective"
origin = [0.0, 0.0, 4.0]
target = [0.0, 0.0, 0.0]
fov_deg = 30.0
width = 128
height = 128
[render]
method = "single-scattering"
spp = 4
steps = 128
light_cache = 64
"""
