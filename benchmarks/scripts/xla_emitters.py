"""XLA:CPU's default (fusion) emitters against its loop emitters
(``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false``, what tests/conftest.py sets for the test run):
compile time of the plane-parallel solver, and the wall time of test files.

    python benchmarks/scripts/xla_emitters.py compile [--nstr 8,16] [--rounds 2]
    python benchmarks/scripts/xla_emitters.py tests FILE [FILE ...]
    python benchmarks/scripts/xla_emitters.py cli CASES.json [--every 7] [--rounds 2]
        [-- CLI ARGS ...]
    python benchmarks/scripts/xla_emitters.py render [SPEC.toml] [--rounds 2]
    python benchmarks/scripts/xla_emitters.py jobs [--only NAME,...] [--rounds 2]

``compile``: one subprocess per setting and round, the settings alternating (ABAB), each pinned
to core 0; in each, the XLA compilation of the one-column solve (``_api._solve_impl``, Lambertian
surface, albedo 0.25) of the shared DISORT case d_earthlike_450nm (40 layers) at each stream
count, after lowering (tracing is not counted), and the HLO instruction count.
``tests``: the test files under both settings at once, one pytest process per core (cores 0 and
1), then again with the cores swapped, so that a drift of the machine's speed hits both alike;
prints each run's wall time and pytest's own time.
``cli``: ``pmastro planeparallel CASES.json -o OUT.json`` (with ``--every N``: every N-th case of
CASES.json) under both settings, alternating, on core 0; wall time of each run, and the largest
relative difference of the outputs between the two settings (over every number in ``outputs``
larger than 1e-12). ``render``: ``pmastro render [SPEC.toml] -o OUT.npy`` (the README's main job
without a spec) the same way: wall time, the time the command reports for the render, and the
largest relative difference of the pixels (above 1e-12 of the image's maximum). ``jobs``: the
CLI's other jobs (``JOBS``: renders of two shipped specs, two fits, a short posterior run, a
dehaze of a shared scene) the same way, each command's wall time (compilation included, as a
user waits for it) and the largest relative difference between the two settings' outputs, over
every array in the .npy / .tif / .fits files and every number in the JSON files they write (a
directory: all of them; keys naming seconds are timings and are skipped): relative, over the
elements above 1e-12 of their array's largest magnitude, and on the array's scale (the
difference over that largest magnitude). The flag must be in the environment before JAX
starts, hence the subprocesses.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

from pmastro.cli import LOOP_EMITTERS as FLAG

# the default named explicitly: pmastro's CLI adds FLAG to an XLA_FLAGS that does not name it
SETTINGS = {"default emitters": "--xla_cpu_use_fusion_emitters=true", "loop emitters": FLAG}
ROOT = pathlib.Path(__file__).resolve().parents[2]

_CHILD = r"""
import sys, time
sys.path.insert(0, "tests/planeparallel")
import jax
jax.config.update("jax_enable_x64", True)
from _pp_common import load_cases
from pmastro.planeparallel import _api, layers_from_components
inp = {c["id"]: c for c in load_cases()}["d_earthlike_450nm"]["inputs"]
lay = layers_from_components(inp["layers"])
kw = dict(mu0=inp["mu0"], view_mu=inp["view_mu"], view_dphi_deg=inp["view_dphi_deg"], albedo=0.25)
for nstr in [int(x) for x in sys.argv[1].split(",")]:
    args, st = _api._checked_inputs(lay, (nstr,), None, None, "direct", **kw)
    f = jax.jit(lambda lay, *a, st=st: _api._solve_impl(lay, *a, **st[0], surface="direct",
                                                        corrections=True))
    lowered = f.lower(lay, *args)
    t0 = time.perf_counter()
    c = lowered.compile()
    dt = time.perf_counter() - t0
    n = sum(1 for line in c.as_text().splitlines() if " = " in line)
    print(f"RESULT {nstr} {dt:.3f} {n}", flush=True)
"""


def _env(flags):
    env = dict(os.environ)
    env["XLA_FLAGS"] = flags
    env["PMASTRO_TEST_XLA"] = "stock"  # the tests' conftest must not add the flag itself
    return env


def _pmastro(args, flags):
    """``python -m pmastro ARGS`` on core 0 under ``flags``: (wall seconds, the finished run)."""
    t0 = time.perf_counter()
    p = subprocess.run(["taskset", "-c", "0", sys.executable, "-m", "pmastro", *args], cwd=ROOT,
                       env=_env(flags), check=True, capture_output=True, text=True)
    return time.perf_counter() - t0, p


def compile_times(nstrs, rounds):
    res = {name: {n: [] for n in nstrs} for name in SETTINGS}
    for r in range(rounds):
        for name, flags in SETTINGS.items():
            out = subprocess.run(["taskset", "-c", "0", sys.executable, "-c", _CHILD,
                                  ",".join(map(str, nstrs))], cwd=ROOT, env=_env(flags),
                                 capture_output=True, text=True, check=True).stdout
            for line in out.splitlines():
                if line.startswith("RESULT"):
                    _, n, dt, count = line.split()
                    res[name][int(n)].append(float(dt))
                    print(f"round {r + 1} {name} nstr {n}: compile {float(dt):.2f} s, "
                          f"{count} HLO instructions", flush=True)
    print("\n| nstr | default emitters: compile [s] (rounds) | loop emitters | loop / default "
          "(medians) |\n| --- | --- | --- | --- |")
    for n in nstrs:
        d, lp = (res[k][n] for k in SETTINGS)
        fmt = lambda v: ", ".join(f"{x:.1f}" for x in v)
        print(f"| {n} | {fmt(d)} | {fmt(lp)} | "
              f"{statistics.median(lp) / statistics.median(d):.2f} |")


def test_times(files):
    rows = []
    for swap in (False, True):
        procs = []
        for i, (name, flags) in enumerate(SETTINGS.items()):
            core = (i + swap) % 2
            cmd = ["taskset", "-c", str(core), sys.executable, "-m", "pytest", "-q",
                   "-p", "no:cacheprovider", "-m", "not slow", *files]
            log = tempfile.TemporaryFile("w+")  # not a pipe: a full pipe would stall the run
            procs.append((name, core, time.perf_counter(), log,
                          subprocess.Popen(cmd, cwd=ROOT, env=_env(flags), stdout=log,
                                           stderr=subprocess.STDOUT, text=True)))
        ends = {}
        while len(ends) < len(procs):  # each run's own end (communicate() would wait in order)
            for name, _, _, _, p in procs:
                if name not in ends and p.poll() is not None:
                    ends[name] = time.perf_counter()
            time.sleep(0.2)
        for name, core, t0, log, _ in procs:
            log.seek(0)
            out = log.read()
            log.close()
            rows.append((name, core, ends[name] - t0, out.strip().splitlines()[-1]))
            print(f"{name} on core {core}: {rows[-1][2]:.0f} s ({rows[-1][3]})", flush=True)
    return rows


def _numbers(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _numbers(v)
    elif isinstance(x, list):
        for v in x:
            yield from _numbers(v)
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        yield float(x)


def cli_times(cases, rounds, extra, every=1):
    times = {name: [] for name in SETTINGS}
    outs = {}
    with tempfile.TemporaryDirectory() as d:
        if every > 1:
            sub = [c for i, c in enumerate(json.loads(pathlib.Path(cases).read_text()))
                   if i % every == 0]
            cases = str(pathlib.Path(d) / "cases.json")
            pathlib.Path(cases).write_text(json.dumps(sub))
        for r in range(rounds):
            for i, (name, flags) in enumerate(SETTINGS.items()):
                out = pathlib.Path(d) / f"out{i}.json"
                wall, _ = _pmastro(["planeparallel", cases, "-o", str(out), *extra], flags)
                times[name].append(wall)
                outs[name] = [c["outputs"] for c in json.loads(out.read_text())]
                print(f"round {r + 1} {name}: {times[name][-1]:.1f} s", flush=True)
    a, b = (list(_numbers(outs[k])) for k in SETTINGS)
    diff = max((abs(x - y) / abs(y) for x, y in zip(a, b, strict=True) if abs(y) > 1e-12),
               default=0.0)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"medians: default {med['default emitters']:.1f} s, loop {med['loop emitters']:.1f} s "
          f"(loop / default {med['loop emitters'] / med['default emitters']:.2f}); largest "
          f"relative difference of the outputs {diff:.1e}")


def render_times(spec, rounds):
    import re

    import numpy as np

    times = {name: [] for name in SETTINGS}
    imgs = {}
    with tempfile.TemporaryDirectory() as d:
        for r in range(rounds):
            for i, (name, flags) in enumerate(SETTINGS.items()):
                out = pathlib.Path(d) / f"img{i}.npy"
                wall, p = _pmastro(["render", *([spec] if spec else []), "-o", str(out)], flags)
                m = re.search(r" in ([0-9.]+) s", p.stdout + p.stderr)
                times[name].append((wall, float(m.group(1)) if m else float("nan")))
                imgs[name] = np.load(out)
                print(f"round {r + 1} {name}: {wall:.1f} s wall, render {times[name][-1][1]} s",
                      flush=True)
    diff = _largest_difference(*({"": imgs[k]} for k in SETTINGS))[0]
    med = {k: [statistics.median(x) for x in zip(*v, strict=True)] for k, v in times.items()}
    print(f"medians (wall, render): default {med['default emitters']}, loop "
          f"{med['loop emitters']}; largest relative pixel difference {diff:.1e}")


SHARED = ROOT.parent / "shared"
# name -> pmastro arguments; {out} is the output path of the run, {tmp} the run's scratch folder
JOBS = {
    "render-shell": ["render", "models/nebulae/shell_mitsuba.toml", "-o", "{out}.npy"],
    "render-sunset": ["render", "models/atmospheres/sunset.toml", "-o", "{out}.npy"],
    "fit-shell": ["fit", "inference/synthetic_shell.toml", "-o", "{out}"],
    "fit-voxel": ["fit", "inference/synthetic_voxel.toml", "-o", "{out}"],
    # the shell's posterior, 400 steps instead of 5000 (--force: summarised although < 50 tau)
    "sample-shell": ["sample", "{tmp}/shell400.toml", "-o", "{out}", "--force", "--no-progress"],
    "dehaze-l8": ["dehaze", str(SHARED / "data/satellite/l8_mol_belgium_20200613_a/toa.tif"),
                  "-o", "{out}.tif", "--quiet"],
}


def _arrays(path):
    """name -> array of every number in the outputs at ``path`` (a file, or a folder of them)."""
    import numpy as np

    files = sorted(path.rglob("*")) if path.is_dir() else [path]
    out = {}
    for f in files:
        key = str(f.relative_to(path)) if path.is_dir() else ""
        if f.suffix == ".npy":
            out[key] = np.load(f)
        elif f.suffix == ".tif":
            import tifffile

            out[key] = tifffile.imread(f)
        elif f.suffix == ".fits":
            from astropy.io import fits

            with fits.open(f) as h:
                for i, hdu in enumerate(h):
                    if hdu.data is not None and hdu.is_image:
                        out[f"{key}[{i}]"] = np.asarray(hdu.data)
        elif f.suffix == ".json":
            def strip(x):
                if isinstance(x, dict):
                    return {k: strip(v) for k, v in x.items() if "second" not in k}
                return [strip(v) for v in x] if isinstance(x, list) else x

            out[key] = np.asarray(list(_numbers(strip(json.loads(f.read_text())))), float)
    return out


def _largest_difference(a, b):
    """Largest differences between two outputs of ``_arrays``: (relative, over the elements
    above 1e-12 of their array's largest magnitude; and on the array's scale, |a - b| over
    that largest magnitude). NaN if an array is missing or changed shape."""
    import numpy as np

    if a.keys() != b.keys():
        return float("nan"), float("nan")
    rel = scaled = 0.0
    for k in a:
        x, y = np.asarray(a[k], float), np.asarray(b[k], float)
        if x.shape != y.shape:
            return float("nan"), float("nan")
        top = max(float(np.max(np.abs(y), initial=0.0)), 1e-300)
        big = np.abs(y) > 1e-12 * top
        if big.any():
            rel = max(rel, float(np.max(np.abs(x - y)[big] / np.abs(y)[big])))
            scaled = max(scaled, float(np.max(np.abs(x - y))) / top)
    return rel, scaled


def job_times(names, rounds):
    rows = []
    for name in names:
        times = {k: [] for k in SETTINGS}
        outs = {}
        with tempfile.TemporaryDirectory() as d:
            spec = pathlib.Path(d) / "shell400.toml"
            spec.write_text((ROOT / "inference/synthetic_shell.toml").read_text()
                            .replace("steps = 5000", "steps = 400"))
            for r in range(rounds):
                for i, (setting, flags) in enumerate(SETTINGS.items()):
                    out = pathlib.Path(d) / f"out{i}_{r}"
                    wall, _ = _pmastro([x.format(out=out, tmp=d) for x in JOBS[name]], flags)
                    times[setting].append(wall)
                    made = [p for p in pathlib.Path(d).iterdir() if p.name.startswith(out.name)]
                    summ = out / "summary.json"
                    if summ.exists():  # a fit: where it ended
                        js = json.loads(summ.read_text())
                        print(f"  {setting}: " + ", ".join(
                            f"{k} {js[k]}" for k in ("successful", "num_steps", "chi2",
                                                     "relative_l2_density_error") if k in js),
                              flush=True)
                    outs[setting] = {}
                    for p in made:
                        outs[setting].update({f"{p.name[len(out.name):]}:{k}": v
                                              for k, v in _arrays(p).items()})
                    print(f"{name} round {r + 1} {setting}: {times[setting][-1]:.1f} s",
                          flush=True)
        rel, scaled = _largest_difference(*(outs[k] for k in SETTINGS))
        med = [statistics.median(times[k]) for k in SETTINGS]
        rows.append((name, med[0], med[1], rel, scaled))
        print(f"{name}: medians default {med[0]:.1f} s, loop {med[1]:.1f} s (loop / default "
              f"{med[1] / med[0]:.2f}); largest difference of the outputs: {rel:.1e} relative, "
              f"{scaled:.1e} of the array's largest magnitude", flush=True)
    print("| job | default emitters [s] | loop emitters [s] | loop / default | largest difference "
          "of the outputs: relative / of the array's largest |\n| --- | --- | --- | --- | --- |")
    for name, t0, t1, rel, scaled in rows:
        print(f"| {name} | {t0:.1f} | {t1:.1f} | {t1 / t0:.2f} | {rel:.1e} / {scaled:.1e} |")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("compile")
    c.add_argument("--nstr", default="8,16")
    c.add_argument("--rounds", type=int, default=2)
    t = sub.add_parser("tests")
    t.add_argument("files", nargs="+")
    k = sub.add_parser("cli")
    k.add_argument("cases")
    k.add_argument("--rounds", type=int, default=2)
    k.add_argument("--every", type=int, default=1)
    k.add_argument("extra", nargs="*", help="more arguments for the CLI (after --)")
    rr = sub.add_parser("render")
    rr.add_argument("spec", nargs="?")
    rr.add_argument("--rounds", type=int, default=2)
    jb = sub.add_parser("jobs")
    jb.add_argument("--only", default=",".join(JOBS))
    jb.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args(argv)
    if a.what == "jobs":
        names = a.only.split(",")
        bad = [n for n in names if n not in JOBS]
        if bad:
            ap.error(f"--only: unknown job(s) {bad}; allowed: {', '.join(JOBS)}")
        job_times(names, a.rounds)
    elif a.what == "render":
        render_times(a.spec, a.rounds)
    elif a.what == "compile":
        compile_times([int(x) for x in a.nstr.split(",")], a.rounds)
    elif a.what == "tests":
        test_times(a.files)
    else:
        cli_times(a.cases, a.rounds, a.extra, a.every)
    return 0


if __name__ == "__main__":
    sys.exit(main())
