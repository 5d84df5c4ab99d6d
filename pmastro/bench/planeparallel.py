"""Benchmark of pmastro.planeparallel against DISORT (``pmastro bench planeparallel``).

Prints (and with ``--write FILE`` appends as Markdown):

1. error against the DISORT references (nstr = 128) versus nstr, and against DISORT at equal nstr;
2. solves per second for 1 layer (Rayleigh, case a) and 40 layers (Earth-like, case d), single
   (jit, one column) and batched (vmap over 64 wavelength x geometry combinations), next to
   pydisort's medians from ``timing.json`` (measured on a shared 2-core x86_64 machine like this
   one) or, with ``--pydisort-timing FILE``, measured on this machine by
   benchmarks/scripts/pydisort_timing.py;
3. the cost of a gradient (reverse mode, w.r.t. tau, ssa, albedo of every layer/column) relative
   to the forward solve;
4. "shared geometry": the same 64 combinations as 8 wavelengths x 8 solar cosines, solved as a
   vmap over wavelengths of a vmap over mu0 in which the wavelength's layers are shared
   (``in_axes=None``): everything that does not depend on mu0 (eigenproblems, elimination of
   the block-tridiagonal matrix, diffuse sources) is computed once per wavelength. Its outputs
   are checked against the same 64 combinations solved as independent columns (1e-10), and the
   gradient of the summed outputs w.r.t. every wavelength's layers and albedo is timed against it:
   forward and gradient in turn, round by round (``--reps`` rounds), and grad / forward is the
   median over rounds of each round's ratio, so that the machine's speed changing during the
   run moves both alike.

Every solve returns the 6 x 3 view grid at TOA (up) and BOA (down), fluxes and the
atmospheric-correction terms; pydisort's "12 dirs" timings are 12 cosines x 3 azimuths x 2 levels.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import statistics
import subprocess
import time

import jax
import jax.numpy as jnp
import numpy as np

from pmastro.phase import Rayleigh
from pmastro.planeparallel import Atmosphere, Layers, layers_from_components, solve

ROOT = pathlib.Path(__file__).resolve().parents[2]
REF = ROOT / "tests" / "data" / "disort"
SHARED_TIMING = ROOT.parent / "shared" / "reference" / "disort" / "timing.json"
VIEW_MU = np.array([0.1, 0.2, 0.4, 0.6, 0.8, 1.0])  # NumPy: importing sets no JAX dtype
DPHI = np.array([0.0, 90.0, 180.0])
SUBSET = ["a_rayleigh_tau0.25_mu0_0.6_A0.25", "a_rayleigh_tau1_mu0_0.2_A0.8",
          "b_isotropic_ssa0.9_tau10_mu0_0.5", "b_isotropic_ssa1_tau1_mu0_1",
          "c_hg_g0.75_ssa0.999_tau8_mu0_1", "c_hg_g0.75_ssa0.9_tau1_mu0_0.5",
          "d_earthlike_450nm"]


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12)))


def error_table(nstrs, all_cases: bool):
    with open(REF / "cases.json", encoding="utf-8") as fh:
        cases = json.load(fh)
    if not all_cases:
        cases = [c for c in cases if c["id"] in SUBSET]
    rows = []
    for n in nstrs:
        e_ref = {"toa": 0.0, "boa": 0.0, "flux": 0.0}
        e_eq = 0.0
        for c in cases:
            inp = c["inputs"]
            s = solve(layers_from_components(inp["layers"]), mu0=inp["mu0"],
                      view_mu=inp["view_mu"], view_dphi_deg=inp["view_dphi_deg"],
                      albedo=inp["surface"]["albedo"], nstr=n)
            o = c["outputs"]
            e_ref["toa"] = max(e_ref["toa"], _rel(s.toa_up_reflectance, o["toa_up_reflectance"]))
            e_ref["boa"] = max(e_ref["boa"], _rel(s.boa_down_diffuse_I, o["boa_down_diffuse_I"]))
            f = o["fluxes"]
            e_ref["flux"] = max(e_ref["flux"], _rel(
                [s.toa_up, s.boa_diffuse_down], [f["toa"]["up"], f["boa"]["diffuse_down"]]))
            eq = o["outputs_by_nstr"][str(n)]
            e_eq = max(e_eq, _rel(s.toa_up_I, eq["toa_up_I"]),
                       _rel(s.boa_down_diffuse_I, eq["boa_down_diffuse_I"]))
        rows.append((n, e_ref["toa"], e_ref["boa"], e_ref["flux"], e_eq))
        print(f"nstr {n:3d}: vs DISORT-128 TOA {e_ref['toa']:.1e} BOA {e_ref['boa']:.1e} "
              f"flux {e_ref['flux']:.1e} | vs DISORT same nstr {e_eq:.1e}", flush=True)
    return rows, len(cases)


def _interleaved_medians(calls, rounds):
    """Median seconds of each ``(fn, args)`` in ``calls``, timed in turn in each of ``rounds``
    rounds (after two calls each to compile), so that a change of the machine's speed during
    the measurement moves every entry alike (this VM's speed moved 2x within a session):
    (the medians, the times of every round per entry)."""
    for fn, args in calls:
        jax.block_until_ready(fn(*args))
        jax.block_until_ready(fn(*args))
    ts = [[] for _ in calls]
    for _ in range(rounds):
        for i, (fn, args) in enumerate(calls):
            t = time.perf_counter()
            jax.block_until_ready(fn(*args))
            ts[i].append(time.perf_counter() - t)
    med = [statistics.median(t) for t in ts]
    return med, ts


def _median_time(fn, args, reps):
    return _interleaved_medians([(fn, args)], reps)[0][0]


def shared_batch(f):
    """The shared-geometry batch of a column solve ``f(layers, mu0, albedo)``: (vmap, lax.map)
    over wavelengths of a vmap over mu0 in which the wavelength's layers are shared, both jitted,
    called as ``(layers stacked over wavelengths, mu0s, albedo per wavelength)``."""
    per_mu0 = jax.vmap(f, in_axes=(None, 0, None))  # layers shared over mu0
    shared_v = jax.jit(jax.vmap(per_mu0, in_axes=(0, None, 0)))
    shared_m = jax.jit(lambda x, m, a: jax.lax.map(lambda t: per_mu0(t[0], m, t[1]), (x, a)))
    return shared_v, shared_m


def _one_layer(nstr):
    def f(tau, mu0, albedo):
        lay = Layers(tau[None], jnp.ones((1,)), phase=Rayleigh())
        s = solve(lay, mu0=mu0, view_mu=VIEW_MU, view_dphi_deg=DPHI, albedo=albedo, nstr=nstr)
        return s
    return f


def _forty_layers(nstr):
    def f(lay, mu0, albedo):
        return solve(lay, mu0=mu0, view_mu=VIEW_MU, view_dphi_deg=DPHI, albedo=albedo, nstr=nstr)
    return f


def _forty_layer_columns(wavelengths):
    """Layers built eagerly (their checks run once, not as callbacks in every solve), stacked."""
    uniq = sorted(set(float(w) for w in np.asarray(wavelengths)))
    built = {w: Atmosphere().layers(w) for w in uniq}
    cols = [built[float(w)] for w in np.asarray(wavelengths)]
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *cols), built[550.0 if 550.0 in built
                                                                          else uniq[0]]


def _scalar(s):
    return (jnp.sum(s.toa_up_reflectance) + jnp.sum(s.boa_down_diffuse_I) + s.toa_up
            + s.S_bottom + s.T_mu0_total)


def _pydisort_timings(path=None):
    """pydisort's median seconds per solve by layer count ("1", "40") and nstr ({} when there
    is no file). Default: ../shared/reference/disort/timing.json (another machine). ``path``: a
    file of ``benchmarks/scripts/pydisort_timing.py``, measured on this machine; there each
    count takes the faster of one column per call and its batch of columns in one call."""
    if path is None:
        if not SHARED_TIMING.exists():
            return {}
        with open(SHARED_TIMING, encoding="utf-8") as fh:
            summ = json.load(fh)["summary_median_s"]
        return {"1": summ["a_rayleigh_1layer_tau0.25 | intensities_12mu_x_3dphi_2levels | "
                          "accur=0"],
                "40": summ["d_earthlike_40layers_550nm | intensities_12mu_x_3dphi_2levels | "
                           "accur=0"]}
    with open(path, encoding="utf-8") as fh:
        summ = json.load(fh).get("summary_median_s", {})
    keys = [k for k in summ if k.split(" | ")[-1].startswith("ncol=")]
    if not keys:
        raise ValueError(f"--pydisort-timing {path}: no 'CASE | ncol=N' rows in its "
                         f"summary_median_s; allowed: a file written by "
                         f"benchmarks/scripts/pydisort_timing.py.")
    out = {}
    for key in keys:
        by_nstr = summ[key]
        layers = "1" if key.startswith("a_rayleigh_1layer") else "40"
        best = out.setdefault(layers, {})
        for n, t in by_nstr.items():
            best[n] = min(best.get(n, t), t)
    return out


def speed_table(nstrs_1, nstrs_40, reps, pyd):
    rows = []
    wl = jnp.repeat(jnp.linspace(400.0, 700.0, 16), 4)  # includes 550 nm
    mu0s = jnp.tile(jnp.array([0.3, 0.5, 0.7, 0.9]), 16)
    alb = jnp.full((64,), 0.25)
    cols40, one40 = _forty_layer_columns(wl) if nstrs_40 else (None, None)
    for nl, nstrs, make, x0, xs in (
            ("1", nstrs_1, _one_layer, jnp.array(0.25), jnp.linspace(0.05, 1.0, 64)),
            ("40", nstrs_40, _forty_layers, one40, cols40)):
        for n in nstrs:
            f = make(n)
            single = jax.jit(f)
            t1 = _median_time(single, (x0, jnp.array(0.6), jnp.array(0.25)), reps)
            batched = jax.jit(jax.vmap(f))
            tv = _median_time(batched, (xs, mu0s, alb), max(3, reps // 3))
            # one column at a time under lax.map: at 40 layers a vmapped batch's working set
            # leaves the cache and costs more per solve than a single column
            mapped = jax.jit(lambda c, m, a, f=f: jax.lax.map(lambda t: f(*t), (c, m, a)))
            tm = _median_time(mapped, (xs, mu0s, alb), max(3, reps // 3))
            tb = min(tv, tm)
            if nl == "1":
                g = jax.jit(jax.vmap(jax.grad(lambda t, m, a, f=f: _scalar(f(t, m, a)),
                                              argnums=(0, 2))))
            else:
                def loss(lay, m, a, f=f):
                    return _scalar(f(lay, m, a))
                g = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 2))))  # all layer leaves, albedo
            tg = _median_time(g, (xs, mu0s, alb), max(3, reps // 3))
            p = pyd.get(nl, {}).get(str(n))
            rows.append((nl, n, t1, tb / 64, tg / tb, p, tv / 64, tm / 64))
            ps = f"{p:.1e}" if p else "n/a"
            sp = f"{p / (tb / 64):.1f}x" if p else "n/a"
            print(f"{nl:>2} layers nstr {n:3d}: single {t1:.2e} s, batched {tb / 64:.2e} s/solve "
                  f"(vmap {tv / 64:.2e}, lax.map {tm / 64:.2e}), grad/forward {tg / tb:.2f}; "
                  f"pydisort {ps} s -> "
                  f"speed-up {sp}", flush=True)
    return rows


SHARED_MU0 = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
SHARED_WL = 8


def _max_rel(a, b):
    """Largest |a - b| over the pytree, relative to each leaf's largest |b|."""
    out = 0.0
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        x, y = np.asarray(x, float), np.asarray(y, float)
        out = max(out, float(np.max(np.abs(x - y)) / max(float(np.max(np.abs(y))), 1e-300)))
    return out


def shared_inputs_40():
    """The shared-geometry 40-layer batch: (layers stacked over SHARED_WL wavelengths 400-700 nm,
    the SHARED_MU0 solar cosines, one albedo per wavelength)."""
    built = [Atmosphere().layers(float(w)) for w in np.linspace(400.0, 700.0, SHARED_WL)]
    xs = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *built)
    return xs, jnp.asarray(SHARED_MU0), jnp.linspace(0.1, 0.4, SHARED_WL)


def shared_table(nstrs_1, nstrs_40, reps, pyd):
    """64 combinations = 8 wavelengths x 8 mu0, mu0 batch sharing each wavelength's layers."""
    xs40, mu0s, alb = shared_inputs_40()
    rows = []
    for nl, nstrs in (("1", nstrs_1), ("40", nstrs_40)):
        if not nstrs:
            continue
        if nl == "1":
            xs = jnp.linspace(0.05, 1.0, SHARED_WL)  # Rayleigh tau per "wavelength"
        else:
            xs = xs40
        # the same 64 combinations as independent columns (wavelength-major)
        cols = jax.tree_util.tree_map(lambda x: jnp.repeat(x, len(SHARED_MU0), axis=0), xs)
        mu0_cols = jnp.tile(mu0s, SHARED_WL)
        alb_cols = jnp.repeat(alb, len(SHARED_MU0))
        for n in nstrs:
            f = (_one_layer if nl == "1" else _forty_layers)(n)
            shared_v, shared_m = shared_batch(f)
            # accuracy: the same solver; the shared batch must reproduce independent columns
            ref = jax.jit(jax.vmap(f))(cols, mu0_cols, alb_cols)
            got = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]),
                                         shared_v(xs, mu0s, alb))
            got_m = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]),
                                           shared_m(xs, mu0s, alb))
            err = max(_max_rel(got, ref), _max_rel(got_m, ref))
            if not err <= 1e-10:
                raise AssertionError(f"shared-geometry outputs differ from per-column outputs by "
                                     f"{err:.1e} (nstr {n}, {nl} layers); allowed: 1e-10")

            # gradient of the outputs summed over the wavelength's 8 mu0, w.r.t. its layers
            # (every leaf: tau, ssa, phase parameters) and albedo
            def loss(x, a, f=f):
                return jnp.sum(jax.vmap(lambda m: _scalar(f(x, m, a)))(mu0s))

            gfun = jax.grad(loss, argnums=(0, 1))
            grad_v = jax.jit(jax.vmap(gfun))
            grad_m = jax.jit(lambda x, a, g=gfun: jax.lax.map(lambda t: g(*t), (x, a)))
            # forward and gradient timed in turn, round by round: grad / forward is the median
            # over rounds of that round's best gradient over its best forward
            (tv, tm, tgv, tgm), ts = _interleaved_medians(
                [(shared_v, (xs, mu0s, alb)), (shared_m, (xs, mu0s, alb)),
                 (grad_v, (xs, alb)), (grad_m, (xs, alb))], max(3, reps))
            tb = min(tv, tm)
            ratio = statistics.median(min(a, b) / min(c, d) for c, d, a, b in zip(*ts, strict=True))
            p = pyd.get(nl, {}).get(str(n))
            rows.append((nl, n, tb / 64, tv / 64, tm / 64, ratio, p, err))
            ps = f"{p:.1e}" if p else "n/a"
            sp = f"{p / (tb / 64):.1f}x" if p else "n/a"
            print(f"{nl:>2} layers nstr {n:3d} shared geometry: {tb / 64:.2e} s/solve "
                  f"(vmap {tv / 64:.2e}, lax.map over wavelengths {tm / 64:.2e}), grad/forward "
                  f"{ratio:.2f} (medians: vmap {tgv / tb:.2f}, lax.map {tgm / tb:.2f}); vs columns "
                  f"{err:.1e}; pydisort {ps} s -> speed-up {sp}", flush=True)
    return rows


def machine():
    try:
        cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = [ln.split(":", 1)[1].strip() for ln in cpu.splitlines()
                 if ln.startswith("Model name")]
    except OSError:
        model = []
    import os

    return (f"{platform.machine()}, {model[0] if model else 'unknown CPU'}, "
            f"{os.cpu_count()} CPUs visible, jax {jax.__version__} on {jax.default_backend()}, "
            f"float64")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="pmastro bench planeparallel", description=__doc__)
    ap.add_argument("--all-cases", action="store_true", help="error table over all 69 cases")
    ap.add_argument("--nstr-error", default="8,16,32,64")
    ap.add_argument("--nstr-1", default="8,16,32,64")
    ap.add_argument("--nstr-40", default="8,16,32")
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument("--shared-nstr-1", default="16,32",
                    help="shared-geometry rows (8 wavelengths x 8 mu0), 1 layer; '' for none")
    ap.add_argument("--shared-nstr-40", default="8,16,32",
                    help="shared-geometry rows, 40 layers; '' for none")
    ap.add_argument("--write", help="append the tables as Markdown to this file")
    ap.add_argument("--pydisort-timing", metavar="FILE",
                    help="pydisort's medians measured on this machine "
                         "(benchmarks/scripts/pydisort_timing.py) instead of timing.json's")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)  # the solver is validated in float64
    ints = lambda s: [int(x) for x in s.split(",") if x]
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print(f"# pmastro.planeparallel benchmark, {stamp}\n# {machine()}", flush=True)
    err, ncase = error_table(ints(args.nstr_error), args.all_cases)
    pyd = _pydisort_timings(args.pydisort_timing)
    src = args.pydisort_timing or "timing.json"
    print(f"# pydisort timings: {src}", flush=True)
    spd = speed_table(ints(args.nstr_1), ints(args.nstr_40), args.reps, pyd)
    shr = shared_table(ints(args.shared_nstr_1), ints(args.shared_nstr_40), args.reps, pyd)
    if args.write:
        lines = [f"\n## Run of {stamp}\n", f"Machine: {machine()}.\n",
                 f"### Error against DISORT ({ncase} cases; max relative error over the 6x3 view "
                 f"grid and fluxes)\n",
                 "| nstr | TOA reflectance vs DISORT nstr=128 | BOA diffuse I vs 128 "
                 "| fluxes vs 128 | intensities vs DISORT at same nstr |",
                 "| --- | --- | --- | --- | --- |"]
        lines += [f"| {n} | {a:.1e} | {b:.1e} | {c:.1e} | {d:.1e} |" for n, a, b, c, d in err]
        lines += ["", "### Speed (median wall time; one solve = 6 mu x 3 dphi at TOA and BOA, "
                  "fluxes, atmospheric-correction terms)\n",
                  "| layers | nstr | single [s] | batched, per solve [s] (64 = 16 wavelengths x "
                  "4 mu0; best of vmap and lax.map) | vmap / lax.map per solve [s] | gradient / "
                  f"forward (batched) | pydisort [s] ({src}) | speed-up batched vs pydisort |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for nl, n, t1, tb, gr, p, tv, tm in spd:
            lines.append(f"| {nl} | {n} | {t1:.2e} | {tb:.2e} | {tv:.1e} / {tm:.1e} | {gr:.2f} | "
                         f"{p:.1e} | {p / tb:.1f}x |" if p else
                         f"| {nl} | {n} | {t1:.2e} | {tb:.2e} | {tv:.1e} / {tm:.1e} | {gr:.2f} "
                         "| n/a | n/a |")
        if shr:
            lines += ["", "### Speed with geometry sharing (64 = 8 wavelengths x 8 mu0; vmap over "
                      "wavelengths of a vmap over mu0 sharing the wavelength's layers)\n",
                      "| layers | nstr | per solve [s] (best) | vmap / lax.map over wavelengths "
                      f"[s] | gradient / forward | pydisort [s] ({src}) | speed-up vs pydisort | "
                      "max rel. diff vs independent columns |",
                      "| --- | --- | --- | --- | --- | --- | --- | --- |"]
            for nl, n, tb, tv, tm, gr, p, err in shr:
                sp = f"{p / tb:.1f}x" if p else "n/a"
                ps = f"{p:.1e}" if p else "n/a"
                lines.append(f"| {nl} | {n} | {tb:.2e} | {tv:.1e} / {tm:.1e} | {gr:.2f} | {ps} "
                             f"| {sp} | {err:.1e} |")
        with open(args.write, "a", encoding="utf-8") as fh:
            fh.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
