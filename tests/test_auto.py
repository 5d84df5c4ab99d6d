"""method = "auto": the graded footprint rule near a star, the tolerance-driven choice measured
against independent references, and the checks on its input."""

import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64, rounding_rtol

from pmastro import auto, media, phase
from pmastro.camera import Perspective
from pmastro.integrators import EmissionAbsorption, SingleScattering
from pmastro.lights import PointLight
from pmastro.render import _graded_1d, focus_of, render
from pmastro.scene import Scene
from pmastro.spec import SpecError, parse

DATA = Path(__file__).parent / "data"
BOX = [[-1.0] * 3, [1.0] * 3]


def test_graded_rule_integrates_a_point_singularity_at_second_order():
    # int_0^1 cos(x) |x - f|^-1/2 dx (QUADPACK with the algebraic weight as the reference):
    # the midpoint rule converges as m^-1/2 here, the graded rule (x = f -+ f s^2) as m^-2
    from scipy.integrate import quad

    for f in (0.0, 0.3, 1.0):
        exact = 0.0
        if f > 0:
            exact += quad(np.cos, 0.0, f, weight="alg", wvar=(0.0, -0.5))[0]
        if f < 1:
            exact += quad(np.cos, f, 1.0, weight="alg", wvar=(-0.5, 0.0))[0]
        errs = []
        for m in (8, 32):
            x, w = _graded_1d(jnp.asarray(f), m, jnp.float64 if X64 else jnp.float32)
            x, w = np.asarray(x, float), np.asarray(w, float)
            assert abs(w.sum() - 1) < 1e-6
            k = w > 0  # f = 0 or 1: the empty side has zero weights at the singularity
            val = np.sum(w[k] * np.cos(x[k]) * np.abs(x[k] - f) ** -0.5)
            errs.append(abs(val - exact) / exact)
        mid = (np.arange(64) + 0.5) / 64
        mid_err = abs(np.mean(np.cos(mid) * np.abs(mid - f) ** -0.5) - exact) / exact
        if X64:
            assert errs[1] < errs[0] / 10, errs                   # ~ m^-2: 16x per 4x nodes
        assert errs[1] < mid_err / 20, (errs, mid_err)


def _homog(n=8):
    scene = Scene(media.Homogeneous(2.0, 0.8, phase.Isotropic(), bounds=BOX),
                  PointLight([0, 0, 0.0], 10.0))
    return scene, Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, n, n)


def test_focus_changes_only_the_pixels_next_to_the_star_and_converges_faster():
    # measured (8x8, 64 equiangular nodes): rel L2 against 256^2 graded rays at the star,
    # plain n x n midpoint 0.0212 / 0.0107 at n = 16 / 32 (first order), graded 0.0208 / 0.0059
    scene, cam = _homog(8)
    assert focus_of(scene, cam) == pytest.approx((4.0, 4.0))
    ss = SingleScattering(64, sampling="equiangular")
    best = render(scene, cam, ss, spp=16, focus="lights", focus_spp=256 * 256)
    e = {}
    for n in (16, 32):
        plain = render(scene, cam, ss, spp=n * n)
        graded = render(scene, cam, ss, spp=n * n, focus="lights")
        diff = (np.abs(graded - plain) / plain)[..., 0] > (1e-12 if X64 else 1e-5)
        assert diff[3:5, 3:5].all()                                 # the 4 pixels at the star
        far = np.ones((8, 8), bool)
        far[2:6, 2:6] = False
        assert not diff[far].any()                                  # unchanged elsewhere
        e[n] = [np.linalg.norm(x - best) / np.linalg.norm(best) for x in (plain, graded)]
    assert e[16][0] / e[32][0] < 2.3                                # plain: first order
    assert e[16][1] / e[32][1] > 3.0                                # graded: ~ n^-1.8
    assert e[32][1] < e[32][0] / 1.5


def test_no_focus_for_a_star_in_an_empty_cavity():
    # a star in a cavity (density 4e-6 of the rim's at the centre, 5e-5 one pixel footprint
    # away at 32 x 32) puts no 1/r peak in the image: no focus. The same shell with gas at the
    # star has one, at the star's pixel corner
    scene, cam = _shell_grid(32)
    assert focus_of(scene, cam) is None
    r = np.linalg.norm(np.stack(np.meshgrid(*[(np.arange(24) + 0.5) / 12 - 1] * 3,
                                            indexing="ij"), -1), axis=-1)
    dens = np.exp(-0.5 * ((r - 0.6) / 0.12) ** 2) + 0.05
    filled = Scene(media.Grid(dens, BOX, sigma_t=6.0, albedo=0.8,
                              phase=phase.HenyeyGreenstein(0.5)), PointLight([0, 0, 0.0], 10.0))
    assert focus_of(filled, cam) == pytest.approx((16.0, 16.0))


@pytest.mark.parametrize("tol", [1e-1, pytest.param(1e-2, marks=pytest.mark.slow),
                                 pytest.param(1e-3, marks=pytest.mark.slow)])
def test_auto_single_scattering_meets_tolerance(tol):
    # reference: closed-form single scattering, 512 equiangular nodes, 32^2 graded rays
    # everywhere and 128^2 at the star (converged far below 1e-3)
    scene, cam = _homog(8)
    ref = render(scene, cam, SingleScattering(512, sampling="equiangular"), spp=32 * 32,
                 focus="lights", focus_spp=128 * 128)
    img, ch = auto.render_auto(scene, cam, tol, orders=1)
    err = np.linalg.norm(img - ref) / np.linalg.norm(ref)
    assert ch.method == "single-scattering"
    assert err <= tol, (err, ch.settings)
    assert ch.predicted_error <= auto.SAFETY * tol
    meta = ch.metadata()
    assert meta["auto.method"] == "single-scattering" and "steps=" in meta["auto.settings"]


def test_auto_picks_emission_absorption_without_scattering():
    m = media.SphericalShell(0.6, 0.15, 3.0, sigma_t=1.0, emission=1.0, bounds=BOX)
    scene = Scene(m)
    cam = Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, 8, 8)
    ref = render(scene, cam, EmissionAbsorption(2048), spp=16 * 16)
    img, ch = auto.render_auto(scene, cam, 1e-2)
    assert ch.method == "emission-absorption"
    assert np.linalg.norm(img - ref) / np.linalg.norm(ref) <= 1e-2


def test_auto_planeparallel_meets_tolerance_against_disort():
    from pmastro.planeparallel import solve
    from pmastro.planeparallel._cli import parse_case

    cases = json.loads((DATA / "disort/cases.json").read_text())
    case = next(c for c in cases if c["id"] == "c_hg_g0.75_ssa0.9_tau1_mu0_0.5")
    lay, kw = parse_case(case, 0)
    ref = np.asarray(case["outputs"]["toa_up_I"])
    chosen = {}
    for tol in (1e-1, 1e-2, 1e-3):
        sol, ch = auto.choose_planeparallel(lay, tol, **kw)
        err = np.linalg.norm(np.asarray(sol.toa_up_I) - ref) / np.linalg.norm(ref)
        assert err <= tol, (tol, err, ch.settings)
        assert ch.predicted_error <= auto.SAFETY * tol
        chosen[tol] = sol, ch.settings["nstr"]
    # the returned solution is the one at the stream count reported; at 0.1 it comes from the
    # first rungs solved in one call (pmastro.planeparallel.solve_ladder)
    sol, n = chosen[1e-1]
    # (bit-equal in float64; float32 rounds the batched and the single solve differently)
    np.testing.assert_allclose(np.asarray(sol.toa_up_I),
                               np.asarray(solve(lay, nstr=n, **kw).toa_up_I),
                               rtol=rounding_rtol(0.0), atol=0)


def test_planeparallel_choice_checks_first():
    lay = object()  # rejected before any solve
    with pytest.raises(ValueError, match="first=0 is not allowed"):
        auto.choose_planeparallel(lay, 1e-2, first=0)


@pytest.mark.parametrize("bad", [0.0, 1.0, -1e-3, float("nan"), "1e-2", True])
def test_bad_tolerance_is_named(bad):
    with pytest.raises(ValueError, match="tolerance"):
        auto.check_tolerance(bad)


SPEC = """
[[media]]
type = "homogeneous"
bounds = [[-1, -1, -1], [1, 1, 1]]
sigma_t = 2.0
albedo = 0.8
phase = {{ type = "isotropic" }}
[[lights]]
type = "point"
position = [0, 0, 0]
intensity = 10.0
[camera]
type = "perspective"
origin = [0, 0, 4]
target = [0, 0, 0]
up = [0, 1, 0]
fov_deg = 30
width = 8
height = 8
[render]
{render}
"""


def test_spec_auto_keys():
    job = parse(SPEC.format(render='method = "auto"\ntolerance = 1e-3\norders = 1'))
    assert job.method == "auto" and job.tolerance == 1e-3 and job.orders == 1
    with pytest.raises(SpecError, match=r"render\.tolerance"):
        parse(SPEC.format(render='method = "auto"\ntolerance = 2.0'))
    with pytest.raises(SpecError, match=r"render\.steps.*auto"):
        parse(SPEC.format(render='method = "auto"\nsteps = 64'))
    with pytest.raises(SpecError, match=r"render\.tolerance.*only used"):
        parse(SPEC.format(render='method = "single-scattering"\ntolerance = 1e-2'))
    with pytest.raises(SpecError, match=r"render\.orders"):
        parse(SPEC.format(render='method = "auto"\norders = 2'))


def test_auto_refuses_a_scene_without_medium():
    cam = Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, 4, 4)
    with pytest.raises(auto.ToleranceError, match="no medium"):
        auto.choose(Scene((), PointLight([0, 0, 0.0], 1.0)), cam, 1e-2)


# ---------------------------------------------------------------------------------------------
# grid media: uniform nodes, the light cache built once, charged as a whole-volume cost


def _shell_grid(n=8):
    # a small shell of the nebula-shell's kind: empty cavity round the star, dense rim
    r = np.linalg.norm(np.stack(np.meshgrid(*[(np.arange(24) + 0.5) / 12 - 1] * 3,
                                            indexing="ij"), -1), axis=-1)
    dens = np.exp(-0.5 * ((r - 0.6) / 0.12) ** 2)
    scene = Scene(media.Grid(dens, BOX, sigma_t=6.0, albedo=0.8,
                             phase=phase.HenyeyGreenstein(0.5)), PointLight([0, 0, 0.0], 10.0))
    return scene, Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, n, n)


def test_prepare_key_ignores_the_camera_ray_nodes():
    a = SingleScattering(16, light_cache=16)
    assert a.prepare_key() == SingleScattering(64, light_cache=16).prepare_key()
    assert a.prepare_key() != SingleScattering(16, light_cache=24).prepare_key()


def test_render_reuses_a_given_prepare_output_exactly():
    scene, cam = _shell_grid(6)
    integ = SingleScattering(24, light_cache=16)
    prepared = integ.prepare(scene)
    a = render(scene, cam, integ, spp=4)
    b = render(scene, cam, integ, spp=4, prepared=prepared)
    # equal to rounding: the eager prepare and the one compiled inside render fuse the light
    # cache's interpolation weights differently (1 ulp apart)
    np.testing.assert_allclose(a, b, rtol=8 * np.finfo(a.dtype).eps, atol=0)
    # and it is used: a different cache gives a different image
    c = render(scene, cam, integ, spp=4, prepared=SingleScattering(light_cache=32).prepare(scene))
    assert np.max(np.abs(c - a)) > 0


def test_auto_uses_uniform_nodes_in_a_grid_and_equiangular_in_closed_form_media():
    # equiangular nodes crowd at the star; a grid's camera optical depth is integrated over
    # the same nodes, so they are only right where it is closed form
    probe = {"albedo_max": 0.8, "tau_max": 3.0, "focus": True}
    for scene, want in ((_shell_grid()[0], "uniform"), (_homog()[0], "equiangular")):
        (fam,) = auto._families(scene, None, 1, 1e-2, probe)
        integ, _ = fam.make({k: v[0] for k, v in fam.dims.items()})
        assert integ.sampling == want


@pytest.mark.slow  # 47 s at 0.1; its pieces (prepare key, reuse, nodes) are default tests
@pytest.mark.parametrize("tol", [1e-1, 1e-2])
def test_auto_meets_tolerance_in_a_grid_medium(tol):
    # reference: uniform nodes, light cache and sub-pixel counts all off auto's ladders
    from pmastro.transmittance import RayMarching

    scene, cam = _shell_grid(8)
    ref = render(scene, cam, SingleScattering(768, light_cache=80, shadow=RayMarching(160)),
                 spp=10 * 10)
    img, ch = auto.render_auto(scene, cam, tol, orders=1)
    err = np.linalg.norm(img - ref) / np.linalg.norm(ref)
    assert err <= tol, (err, ch.settings)
    assert ch.prepared is not None        # the pilot's light cache, reused by the render


class _FakePilot:
    """Pilot images with a known error per setting: I = 1 + sum_k c_k 4^-level_k (second
    order in a doubling ladder), one pixel, cost 1 s per rung sum."""

    def __init__(self, c):
        self.c, self.last_full_s = c, 0.0
        self.b_built = []  # the rungs of "b" rendered

    def pixels(self, integ, spp, rows, cols, focus_spp=None):
        lv = integ
        self.b_built.append(lv.get("b", 0))
        self.last_full_s = 1.0 + sum(lv.values())
        return np.array([[1.0 + sum(self.c[k] * 4.0 ** -lv[k] for k in lv)]]), 0.0

    def prepare(self, integ):
        return None, 0.0


def _fake_family(tops):
    return auto._Family("fake", {k: list(range(n)) for k, n in tops.items()},
                        lambda s: (dict(s), 1))


def test_ladder_top_counts_with_its_extrapolated_error():
    # "a" reaches its top (3 rungs) with 0.16 x 4^-2 = 0.01 left; its last difference 0.03 and
    # ratio 1/4 extrapolate to 0.03 x (1/4) / (3/4) = 0.01: accepted at tolerance 0.1 (target
    # 0.05, with b's 0.03), refused at 1e-3 once b is at its top too
    pilot = _FakePilot({"a": 0.16, "b": 0.02})
    w = np.ones(1)
    st, err, secs = auto._ladder_det(pilot, _fake_family({"a": 3, "b": 6}), 0.1, [0], [0], w)
    assert st is not None and err <= auto.SAFETY * 0.1
    st, err, secs = auto._ladder_det(pilot, _fake_family({"a": 3, "b": 6}), 1e-3, [0], [0], w)
    assert st is None and math.isinf(secs) and err > auto.SAFETY * 1e-3


@pytest.mark.parametrize("reuse", [False, True])
def test_a_prepare_only_setting_is_rendered_at_the_rung_the_pilot_built(reuse, monkeypatch):
    # "b" changes only prepare (a light cache): the pilot builds b's rung above the base to
    # measure its difference, so the choice renders that rung, with that rung's error
    # d r / (1 - r). Same choice as without the flag, one build fewer: without it the pilot
    # builds the rung above the chosen one only to measure the chosen one's error. (With
    # REUSE the two ascents fit a's order from differences taken at other bases, and this
    # case is borderline, 0.0499 against the target 0.05: the same choice only without it)
    monkeypatch.setattr(auto, "REUSE", reuse)
    c = {"a": 0.08, "b": 0.64}
    w = np.ones(1)
    for tol in (0.1, 0.01):
        fam = _fake_family({"a": 6, "b": 6})
        p0 = _FakePilot(c)
        st0, err0, secs0 = auto._ladder_det(p0, fam, tol, [0], [0], w)
        fam.prepare_only = ("b",)
        p1 = _FakePilot(c)
        st1, err1, secs1 = auto._ladder_det(p1, fam, tol, [0], [0], w)
        assert secs1 == 1.0 + sum(st1.values()) and secs0 == 1.0 + sum(st0.values())
        if not reuse:
            assert st1 == st0
        assert err1 <= auto.SAFETY * tol
        # the true error (the fake's errors are aligned: their sum) meets the tolerance
        assert sum(c[k] * 4.0 ** -st1[k] for k in c) <= tol
        assert max(p0.b_built) == st0["b"] + 1 and max(p1.b_built) == st1["b"]


class _DearPreparePilot(_FakePilot):
    """As _FakePilot, but "b" changes only ``prepare``, whose cost grows 8x per rung (a light
    cache ~ R^4 on rungs of 1.5x), and a rung of "a" costs 2 s per image."""

    def pixels(self, integ, spp, rows, cols, focus_spp=None):
        out = super().pixels(integ, spp, rows, cols, focus_spp)
        self.last_full_s = 1.0 + 2.0 * integ["a"]
        return out

    def prepare(self, integ):
        return None, 0.01 * 8.0 ** integ["b"]


def test_a_prepare_only_climb_is_priced_at_the_build_it_causes():
    # b is rendered one rung above its base, so climbing it builds the rung above that: priced
    # at the measured step (the rung below), b looked 8x cheaper than it is, and the ascent
    # rendered b = 3 (5.1 s of prepare) where b = 2 meets the target at 0.64 s (nebula-shell at
    # 1e-3: the 128^3 cache, 18 of the pilot's 25 s)
    c = {"a": 0.32, "b": 0.32}
    fam = _fake_family({"a": 8, "b": 8})
    fam.prepare_only = ("b",)
    st, err, secs = auto._ladder_det(_DearPreparePilot(c), fam, 0.1, [0], [0], np.ones(1))
    assert err <= auto.SAFETY * 0.1
    assert sum(c[k] * 4.0 ** -st[k] for k in c) <= 0.1  # the true error (aligned: a sum)
    # the cheapest rendered settings meeting the target (brute force over both ladders)
    best = min((1.0 + 2.0 * a + 0.01 * 8.0**b, a, b) for a in range(8) for b in range(8)
               if auto._combine([c[k] * 4.0 ** -x for k, x in (("a", a), ("b", b))])
               <= auto.SAFETY * 0.1)
    assert (st["a"], st["b"]) == best[1:] and secs == pytest.approx(best[0])


class _DoublingPilot(_FakePilot):
    """As _FakePilot, but each rung of "a" doubles the time; records the rungs run."""

    def pixels(self, integ, spp, rows, cols, focus_spp=None):
        out = super().pixels(integ, spp, rows, cols, focus_spp)
        self.last_full_s = 2.0 ** integ["a"]
        self.ran = getattr(self, "ran", []) + [integ["a"]]
        return out


def test_a_rung_predicted_over_the_budget_is_not_run():
    # the budget is 5 s (another method's prediction): after 1, 2, 4 s the next rung is
    # predicted at 8 s from the ladder's growth, so it is not run (a photon-beam pilot ran
    # 131k photons, 7 s, only to find them over the budget); the family is refused
    pilot = _DoublingPilot({"a": 1.0})
    st, err, secs = auto._ladder_det(pilot, _fake_family({"a": 6}), 1e-3, [0], [0], np.ones(1),
                                     budget=5.0)
    assert st is None and math.isinf(secs)
    assert max(pilot.ran) == 2, pilot.ran


class _RegimePilot(_FakePilot):
    """As _FakePilot, but "a" changes ``prepare``, whose seconds follow ``work`` per rung (a
    change of scheme after rung 1: 1, 4, 2, ...; radiosity all pairs -> coarse-to-fine), and
    the pixels cost 0.1 s per rung sum."""

    work = (1.0, 4.0, 2.0, 6.0, 18.0)

    def pixels(self, integ, spp, rows, cols, focus_spp=None):
        out = super().pixels(integ, spp, rows, cols, focus_spp)
        self.last_full_s = 0.1 * (1.0 + integ["a"])
        self.ran = getattr(self, "ran", []) + [integ["a"]]
        return out

    def prepare(self, integ):
        return None, self.work[integ["a"]]


@pytest.mark.parametrize("model", [False, True])
def test_a_rung_that_changes_scheme_is_predicted_by_the_familys_work_model(model):
    # budget 8 s: after rungs of 1.1 and 4.2 s the next is ~16 s at the ladder's growth, so
    # without a model it is not run and the family is refused (nebula-shell's radiosity at
    # 0.1, 24^3 cells, in a slow phase); with the family's prepare work it is predicted at
    # 2 + 0.4 s (its real 2.3 s), run and chosen, and the rung above it (6.4 s) is run too,
    # to measure its error
    pilot = _RegimePilot({"a": 0.5})
    fam = _fake_family({"a": 5})
    if model:
        fam.prepare_work = lambda s: _RegimePilot.work[s["a"]]
    st, err, secs = auto._ladder_det(pilot, fam, 0.1, [0], [0], np.ones(1), budget=8.0)
    if not model:
        assert st is None and math.isinf(secs) and max(pilot.ran) == 1, pilot.ran
        return
    assert st == {"a": 2} and secs == pytest.approx(2.3), (st, pilot.ran)
    assert err <= auto.SAFETY * 0.1 and 0.5 * 4.0 ** -st["a"] <= 0.1  # the true error
    assert max(pilot.ran) == 3
    # a ladder at its top is not priced (there is no rung above it)
    fam = _fake_family({"a": 2})
    fam.prepare_work = lambda s: _RegimePilot.work[s["a"]]
    st, err, secs = auto._ladder_det(_RegimePilot({"a": 0.5}), fam, 1e-3, [0], [0], np.ones(1))
    assert st is None and math.isinf(secs)


def test_radiosity_prepare_work_counts_the_pairs_of_either_scheme():
    from pmastro.integrators._radiosity import VolumetricRadiosity

    assert VolumetricRadiosity(cells=16).pair_count == 16 ** 6
    assert not VolumetricRadiosity(cells=16).two_level
    v = VolumetricRadiosity(cells=24)
    assert v.two_level and v.pair_count == 216 * 24 ** 3 + 12 ** 6 < 16 ** 6


class _MultiplyingPilot(_FakePilot):
    """As _FakePilot, but the time is 1.5^a x 4^s: two per-pixel settings whose costs multiply
    (camera nodes x sub-pixel rays)."""

    def pixels(self, integ, spp, rows, cols, focus_spp=None):
        out = super().pixels(integ, spp, rows, cols, focus_spp)
        self.last_full_s = 1.5 ** integ["a"] * 4.0 ** integ["s"]
        return out


def test_a_necessary_per_pixel_climb_comes_before_an_optional_one():
    # at tolerance 1e-2 (target 5e-3) s's error alone (estimated 8e-3) passes the target, a's
    # (2e-3) does not. By error removed per second a came first (2e-3 / 0.5 s against
    # 8e-3 / 3 s), and s's climb, needed anyway, then cost 1.5x more: (1, 1) at 6 s where
    # (0, 1) meets the target at 4 s (the sky at 1e-2: 64 nodes before 4 rays per pixel)
    c = {"a": 0.00133, "s": 0.0053}
    st, err, secs = auto._ladder_det(_MultiplyingPilot(c), _fake_family({"a": 8, "s": 8}),
                                     1e-2, [0], [0], np.ones(1))
    assert err <= auto.SAFETY * 1e-2
    assert sum(c[k] * 4.0 ** -st[k] for k in c) <= 1e-2  # the true error (aligned: a sum)
    assert (st["a"], st["s"]) == (0, 1) and secs == pytest.approx(4.0)


def test_a_ladder_at_its_top_is_never_climbed():
    # "a" tops out with error left; "b" changes nothing (zero gain, a tie with the top ladder):
    # the ascent climbs b to its top and then refuses, instead of stepping past a's last rung
    # (it raised IndexError)
    pilot = _FakePilot({"a": 0.16, "b": 0.0})
    st, err, secs = auto._ladder_det(pilot, _fake_family({"a": 2, "b": 4}), 1e-3, [0], [0],
                                     np.ones(1))
    assert st is None and math.isinf(secs) and err > auto.SAFETY * 1e-3


class _FreeRungPilot(_FakePilot):
    """As _FakePilot, but raising "s" is timed as slightly cheaper (timing noise)."""

    def pixels(self, integ, spp, rows, cols, focus_spp=None):
        out = super().pixels(integ, spp, rows, cols, focus_spp)
        self.last_full_s = 1.0 + integ["a"] - 1e-3 * integ["s"]
        return out


def test_a_rung_timed_as_free_is_not_climbed_on_a_negligible_gain():
    # "s" is converged (error 1e-11) and its rung is timed as free: before COST_FLOOR its
    # gain per second, 1e-11 / 1e-9, beat a's real one, 0.03 / 1 s, and the ascent climbed s
    # to its top first (the sky's shadow nodes, where every later rung then cost more)
    pilot = _FreeRungPilot({"a": 0.5, "s": 1e-11})
    st, err, secs = auto._ladder_det(pilot, _fake_family({"a": 8, "s": 6}), 1e-2, [0], [0],
                                     np.ones(1))
    assert st is not None and err <= auto.SAFETY * 1e-2
    assert st["s"] == 0, st


def test_rung_ratio_on_the_ladders_own_scale():
    # doubling ladder: the ratio of the differences itself
    h = auto._scale("steps", [8, 16, 32, 64])
    assert auto._rung_ratio(h, 2, 0.03, 0.12) == pytest.approx(0.25, rel=1e-9)
    assert auto._rung_ratio(h, 1, 0.1, None) == pytest.approx(0.5)  # first order at first
    # n x n sub-pixel ladder (n = 1, 2, 4, 6, 8, 12, 16), errors exactly C / n^2: the ratio
    # recovers the true error ratio, and d / (1 - r) the true error, at every rung
    spp = [1, 4, 16, 36, 64, 144, 256]
    n = np.sqrt(spp)
    e = 0.3 / n**2
    h = auto._scale("spp", spp)
    for i in range(1, len(spp) - 1):
        d, d_prev = e[i] - e[i + 1], e[i - 1] - e[i]
        r = auto._rung_ratio(h, i, d, d_prev)
        assert r == pytest.approx(e[i + 1] / e[i], rel=1e-6), i
        assert d / (1 - r) == pytest.approx(e[i], rel=1e-6)
    # the plain ratio of differences on the step n = 4 -> 6 -> 8 (i = 3): 0.35, and the error
    # 1.5x too small -- what the ascent used before
    i = 3
    q = (e[i] - e[i + 1]) / (e[i - 1] - e[i])
    assert (e[i] - e[i + 1]) / (1 - q) < 0.7 * e[i]
    # a difference that grew (no convergence yet): the slowest order, ratio near 1 (clipped
    # to 0.75 by the ascent)
    assert auto._rung_ratio(h, 3, 2e-3, 1e-3) > 0.95


def test_preview_is_capped_and_its_pilot_sample_stays_unbiased():
    # a 96 x 80 image with a bright spot narrower than a preview block and a star: the preview
    # renders ~n_max block centres plus the star's neighbours, and the pilot's weighted sum of
    # any pixel quantity x stays unbiased whatever p the preview gives: its mean over the
    # sampling offset (2000 stratified offsets: piecewise constant in the offset, so exact to
    # ~1/2000 of its range) is the sum itself
    H, W, n_max = 96, 80, 256
    yy, xx = np.mgrid[0:H, 0:W]
    img = (1.0 + 50.0 * np.exp(-((yy - 42.0) ** 2 + (xx - 18.0) ** 2) / 8.0))[..., None]
    rows, cols, expand = auto._preview_pixels(H, W, n_max, focus=np.array([60.2, 70.6]))
    assert rows.size <= n_max + 9
    assert {(70, 60), (71, 61)} <= set(zip(rows.tolist(), cols.tolist(), strict=True))
    full = expand(img[rows, cols])
    assert full.shape == img.shape
    np.testing.assert_array_equal(full[70, 60], img[70, 60])  # the star's pixels as rendered
    assert full.max() < 0.5 * img.max()  # the spot falls between block centres
    x = (img[..., 0] - 1.0) ** 2 + 0.1 * xx  # what the pilot estimates a sum of
    ests = []
    for u0 in (np.arange(2000) + 0.5) / 2000:
        r, c, w = auto._pilot_sample(full, 64, offset=u0)
        ests.append(np.sum(w * x[r, c]))
    assert np.mean(ests) == pytest.approx(x.sum(), rel=2e-3)
    # small images: every pixel previewed, as before
    rows, cols, expand = auto._preview_pixels(16, 16, 256)
    assert rows.size == 256 and np.array_equal(expand(img[:16, :16].reshape(-1, 1)),
                                               img[:16, :16])


def test_settings_errors_combine_in_quadrature_and_still_meet_the_tolerance_aligned():
    # three settings with equal, aligned (same-sign) errors: the sum is the true error. In
    # quadrature the ascent stops sooner than with the sum, and since target = tol / 2 and
    # sqrt(3) / 2 < 1 the true error still meets the tolerance (up to four settings)
    c = {"a": 0.15, "b": 0.15, "s": 0.15}
    fam = lambda: _fake_family({"a": 8, "b": 8, "s": 8})  # noqa: E731
    out = {}
    for mode in ("linear", "quadrature"):
        old, auto.COMBINE = auto.COMBINE, mode
        try:
            out[mode] = auto._ladder_det(_FakePilot(c), fam(), 1e-2, [0], [0], np.ones(1))
        finally:
            auto.COMBINE = old
    for st, err, _secs in out.values():
        assert st is not None and err <= auto.SAFETY * 1e-2
        assert sum(c[k] * 4.0 ** -st[k] for k in c) <= 1e-2  # the true error
    assert out["quadrature"][2] < out["linear"][2]  # cheaper
    assert auto._combine([3.0, 4.0]) == pytest.approx(5.0)


def test_reuse_keeps_the_estimates_of_settings_not_climbed_and_checks_them_at_the_stop():
    # three independent settings: with REUSE a climb re-measures only the setting climbed, so
    # fewer pilot images are rendered; the stop is still decided on estimates all measured at
    # the final base (every setting's rung above it was rendered), and the tolerance is met
    c = {"a": 0.3, "b": 0.1, "s": 0.05}
    out = {}
    for reuse in (False, True):
        old, auto.REUSE = auto.REUSE, reuse
        try:
            pilot = _FakePilot(c)
            pilot.seen = []
            orig = pilot.pixels

            def pixels(integ, *a, pilot=pilot, orig=orig, **k):
                pilot.seen.append(tuple(sorted(integ.items())))
                return orig(integ, *a, **k)

            pilot.pixels = pixels
            st, err, _ = auto._ladder_det(pilot, _fake_family({"a": 8, "b": 8, "s": 8}), 1e-3,
                                          [0], [0], np.ones(1))
        finally:
            auto.REUSE = old
        assert st is not None and err <= auto.SAFETY * 1e-3
        assert sum(c[k] * 4.0 ** -st[k] for k in c) <= 1e-3  # the true error (aligned)
        for q in st:  # every setting's rung above the chosen one was rendered
            up = dict(st)
            up[q] += 1
            assert tuple(sorted(up.items())) in pilot.seen
        out[reuse] = len(set(pilot.seen))
    assert out[True] < out[False], out


def test_the_path_tracer_estimates_along_flights_for_a_star_inside_the_medium():
    # a star inside gas: NEE along flights (the vertices' 1/r^2 has infinite variance); in
    # nebula-shell's cavity the vertex form
    probe = {"albedo_max": 0.8, "tau_max": 3.0, "focus": True}
    for scene, want in ((_shell_grid()[0], "vertex"), (_homog()[0], "segment")):
        fams = auto._families(scene, None, "all", 1e-2, probe)
        (pt,) = [f for f in fams if f.name == "path-tracing"]
        integ, _ = pt.make({k: v[0] for k, v in pt.dims.items()})
        assert integ.nee == want
