"""``pmastro dehaze INPUT -o OUTPUT [...]``: surface reflectance from a hazy TOA image.

Writes OUTPUT (float32 surface reflectance, 0-1, NaN = nodata), OUTPUT_sigma (1-sigma),
OUTPUT_flags (1 nodata, 2 saturated; GeoTIFF only) and OUTPUT_atmosphere.json (AOD550, Angstrom
exponent, uncertainties, model). Bad input: a message on stderr, exit code 2, no output file.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

USAGE = "pmastro dehaze INPUT -o OUTPUT [--sensor ...] [options]"


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise ValueError(message)


def _parser():
    p = _Parser(prog="pmastro dehaze", description=__doc__.splitlines()[0])
    p.add_argument("input", help="TOA image: GeoTIFF, PNG/JPEG (RGB) or EXR")
    p.add_argument("-o", "--output", required=True, help="output .tif or .exr")
    p.add_argument("--sensor", help="sentinel2_msi, landsat8_oli, rgb_camera or a .toml path")
    p.add_argument("--bands", help="the file's bands in order, e.g. B02,B03,B04,B08")
    p.add_argument("--sun-zenith", type=float, help="deg")
    p.add_argument("--view-zenith", type=float, help="deg (default 0 if not in metadata)")
    p.add_argument("--relative-azimuth", type=float,
                   help="|sun azimuth - view azimuth| deg (default 0 if not in metadata)")
    p.add_argument("--meta", help="metadata file (meta.json, *_MTL.txt/json, angles JSON)")
    p.add_argument("--aerosol", default="continental",
                   help="aerosol type: continental, maritime, urban, desert")
    p.add_argument("--pressure", type=float, default=1013.25, help="surface pressure hPa")
    p.add_argument("--noise", type=float, default=0.002,
                   help="sensor noise, 1-sigma in TOA reflectance (default 0.002)")
    p.add_argument("--band-integration", type=int, default=5, metavar="N",
                   help="wavelengths per band for the solar-weighted band terms (1: centre)")
    p.add_argument("--posterior", choices=("grid", "emcee"), default="grid",
                   help="atmosphere posterior: deterministic 2-D quadrature (default) or emcee")
    p.add_argument("--steps", type=int, default=600,
                   help="emcee steps (16 walkers; with --posterior emcee)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preview", help="before/after PNG")
    p.add_argument("--tile", metavar="N",
                   help="process a GeoTIFF tile by tile (N x N px windows, a multiple of 16; "
                        "0: in memory). Default: tiles of 1024 above 4096x4096 px")
    p.add_argument("--quiet", action="store_true")
    return p


def run(args) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    from ._io import read_scene
    from ._sensors import load_sensor

    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr))
    t0 = time.perf_counter()
    if args.sensor is not None:
        load_sensor(args.sensor)  # an unknown sensor is reported before anything is read
    if args.band_integration < 1:
        raise ValueError(f"--band-integration={args.band_integration}: allowed >= 1.")
    if args.noise is not None and not (args.noise > 0):
        raise ValueError(f"--noise={args.noise}: allowed > 0.")
    from pathlib import Path
    for o in (args.output, args.preview):
        if o is not None and not Path(o).resolve().parent.is_dir():
            raise ValueError(f"output folder {str(Path(o).resolve().parent)!r} does not exist.")
    if Path(args.output).suffix.lower() not in (".tif", ".tiff", ".exr"):
        raise ValueError(f"output {args.output!r}: allowed extensions .tif/.tiff or .exr.")
    tile = _choose_tile(args)
    if tile:
        from ._io import open_scene_tiled
        scene = open_scene_tiled(args.input, meta=args.meta, sensor_default=args.sensor)
        try:
            return _run_checked(args, scene, tile, say, t0)
        finally:
            scene.close()
    scene = read_scene(args.input, meta=args.meta, sensor_default=args.sensor)
    return _run_checked(args, scene, 0, say, t0)


def _choose_tile(args) -> int:
    """``--tile`` checked; without it, tiles above AUTO_TILE_PIXELS for GeoTIFF in and out."""
    from pathlib import Path

    from ._tiles import AUTO_TILE_PIXELS, DEFAULT_TILE, check_tile

    tif = (".tif", ".tiff")
    if args.tile is not None:
        try:
            t = int(args.tile)
        except ValueError:
            raise ValueError(f"--tile={args.tile!r}: allowed 0 (untiled) or a multiple of 16 "
                             f"in [64, 16384].") from None
        t = check_tile(t)
        if t and Path(args.output).suffix.lower() not in tif:
            raise ValueError(f"--tile={t}: tiled processing writes GeoTIFF; output "
                             f"{args.output!r} is not .tif/.tiff (use --tile 0).")
        return t
    if not (Path(args.input).suffix.lower() in tif and Path(args.output).suffix.lower() in tif
            and Path(args.input).is_file()):
        return 0
    import tifffile
    try:
        with tifffile.TiffFile(args.input) as tf:
            shape = tf.series[0].shape
            contig = tf.pages[0].planarconfig == 1 and tf.pages[0].samplesperpixel > 1
    except Exception:  # unreadable: read_scene names the problem
        return 0
    hw = shape[:2] if (len(shape) == 2 or contig) else shape[-2:]
    return DEFAULT_TILE if int(np.prod(hw)) > AUTO_TILE_PIXELS else 0


def _run_checked(args, scene, tile, say, t0) -> dict:
    from ._io import write_outputs
    from ._model import check_geometry
    from ._pipeline import dehaze
    from ._sensors import load_sensor

    if scene.sensor is None:
        raise ValueError("the sensor is unknown: give --sensor (sentinel2_msi, landsat8_oli, "
                         "rgb_camera or a .toml path).")
    sensor = load_sensor(scene.sensor)
    shape = scene.shape if tile else scene.toa.shape
    nb = shape[0]
    names = args.bands.split(",") if args.bands else scene.band_names
    if names is None:
        if nb != len(sensor.bands):
            raise ValueError(f"the file has {nb} bands and no band names: give --bands (sensor "
                             f"{sensor.name} has {len(sensor.bands)} bands).")
        names = list(sensor.band_names)
    if len(names) != nb:
        raise ValueError(f"wrong band count: the file has {nb} bands but {len(names)} band names "
                         f"were given ({','.join(names)}).")
    bands = sensor.select(names)
    g = dict(scene.geometry)
    for key, val in (("sun_zenith", args.sun_zenith), ("view_zenith", args.view_zenith),
                     ("relative_azimuth", args.relative_azimuth)):
        if val is not None:
            g[key] = val
    if "sun_zenith" not in g:
        raise ValueError("sun zenith unknown: no metadata gives it; pass --sun-zenith DEG.")
    g.setdefault("view_zenith", 0.0)
    g.setdefault("relative_azimuth", 0.0)
    geo = check_geometry(g["sun_zenith"], g["view_zenith"], g["relative_azimuth"])
    if not tile:
        valid = np.all(np.isfinite(scene.toa), axis=0)
        if valid.sum() < 100:
            raise ValueError(f"only {int(valid.sum())} valid pixels in {args.input}.")
    for b in bands:
        if b.gas_note:
            say(f"note: band {b.name}: {b.gas_note}; left out of the atmosphere estimation")
    use = np.array([not b.gas_note for b in bands])
    if not use.any():
        raise ValueError("no band usable for the estimation (all have unmodelled gases).")
    say(f"pmastro dehaze: {shape[2]}x{shape[1]} px, {nb} bands "
        f"({sensor.name}: {','.join(b.name for b in bands)}), sun zenith {geo[0]:.2f}, view "
        f"zenith {geo[1]:.2f}, relative azimuth {geo[2]:.2f} deg")
    idx = None
    if args.preview:
        idx = _rgb_index(bands)
        if idx is None:
            raise ValueError("--preview needs red, green and blue bands.")

    def summary(post, lut, counts):
        return {
            "input": str(args.input), "sensor": sensor.name, "bands": [b.name for b in bands],
            "geometry_deg": {"sun_zenith": geo[0], "view_zenith": geo[1],
                             "relative_azimuth": geo[2]},
            **post.summary(),
            "model": {"forward": "rho_toa = rho_path + T_down T_up rho_s / (1 - S rho_s), "
                                 "plane-parallel discrete ordinates (pmastro.planeparallel)",
                      "aerosol_type": args.aerosol, "pressure_hpa": args.pressure,
                      "nstr": lut.nstr,
                      "band_model": ("centre wavelength" if lut.n_wavelengths == 1 else
                                     f"solar-weighted mean over {lut.n_wavelengths} "
                                     f"wavelengths of the box response"),
                      "estimation": "dark objects (1st percentile of 3x3-mean TOA) with priors "
                                    "on their surface reflectance; optimistix MAP, "
                                    + ("grid-quadrature" if args.posterior == "grid"
                                       else "emcee") + " posterior",
                      "bands_in_estimation": [b.name for b, u in zip(bands, use, strict=True)
                                              if u],
                      "noise_sd": args.noise},
            "atmosphere_terms": {  # what the inversion used, full precision
                "rho_path": [float(x) for x in np.asarray(post.terms.path)],
                "t": [float(x) for x in np.asarray(post.terms.t)],
                "s": [float(x) for x in np.asarray(post.terms.s)],
                "cov_path_t_s": np.asarray(post.terms_cov, float).tolist()},
            **counts,
            **({"tiling": {"tile_px": tile, "engine": "dask"}} if tile else {}),
            "notes": scene.notes,
        }

    if tile:
        from ._tiles import dehaze_tiled
        post, lut, paths, counts = dehaze_tiled(
            scene, bands, geo, args.output, tile=tile, noise_sd=args.noise,
            aerosol=args.aerosol, pressure_hpa=args.pressure, n_steps=args.steps,
            method=args.posterior,
            seed=args.seed, use=use, n_wavelengths=args.band_integration, summary=summary,
            preview=None if idx is None else (args.preview, idx), say=say)
        doc = summary(post, lut, counts)
    else:
        sr, sd, post, lut = dehaze(scene.toa, bands, geo, valid=valid & ~scene.saturated,
                                   noise_sd=args.noise, aerosol=args.aerosol,
                                   pressure_hpa=args.pressure, n_steps=args.steps,
                                   method=args.posterior,
                                   seed=args.seed, use=use, progress=not args.quiet,
                                   n_wavelengths=args.band_integration)
        nod = ~valid
        flags = (nod.astype(np.uint8) | (scene.saturated.astype(np.uint8) << 1))
        doc = summary(post, lut, {"n_nodata_pixels": int(nod.sum()),
                                  "n_saturated_pixels": int(scene.saturated.sum())})
        preview = None if idx is None else (args.preview, (scene.toa, sr, idx))
        paths = write_outputs(args.output, sr, sd, flags, [b.name for b in bands], doc,
                              geotags=scene.geotags, preview=preview)
    say(f"AOD550 = {post.aod_550:.3f} +- {post.aod_550_sd:.3f}, Angstrom = "
        f"{post.angstrom_exponent:.2f} +- {post.angstrom_exponent_sd:.2f}")
    say(f"wrote {', '.join(str(p) for p in paths.values() if p is not None)}"
        f"{', ' + args.preview if args.preview else ''} in {time.perf_counter() - t0:.1f} s")
    return doc


def _rgb_index(bands):
    def find(lo, hi):
        for i, b in enumerate(bands):
            if lo <= b.centre_nm < hi:
                return i
        return None
    idx = [find(600, 700), find(520, 600), find(430, 520)]
    return None if None in idx else idx


def main(argv: list[str]) -> int:
    try:
        run(_parser().parse_args(argv))
    except SystemExit as e:  # --help
        return int(e.code or 0)
    except (ValueError, OSError) as e:
        print(f"pmastro dehaze: error: {e}", file=sys.stderr)
        return 2
    return 0
