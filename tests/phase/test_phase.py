"""Phase functions against closed forms and quadrature (see tests/references.py).

Every phase function: normalisation, mean cosine, Legendre moments, chi-square of sampling against
the binned exact probabilities, sampled directions, inverse-CDF property, gradients, bad input,
and jit / vmap / grad.
"""

import os
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy import stats

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import references as ref  # noqa: E402

from pmastro.phase import (  # noqa: E402
    AbstractPhaseFunction,
    DoubleHG,
    HenyeyGreenstein,
    Isotropic,
    Mixture,
    Rayleigh,
    mix,
)

X64 = jax.config.jax_enable_x64
G_VALUES = [-0.99, -0.5, 0.0, 1e-7, 0.5, 0.99]


def _cases():
    cases = {
        "isotropic": Isotropic(),
        "rayleigh_0": Rayleigh(0.0),
        "rayleigh_0.0279": Rayleigh(0.0279),
        "double_hg": DoubleHG(0.9, -0.4, 0.7),
        "mixture": Mixture((HenyeyGreenstein(0.8), Rayleigh(0.03), Isotropic()), [0.5, 0.3, 0.2]),
    }
    for g in G_VALUES:
        cases[f"hg_{g:g}"] = HenyeyGreenstein(g)
    return cases


CASES = _cases()
IDS = list(CASES)
MIX2D = Mixture((HenyeyGreenstein(0.85), Rayleigh(0.03)),
                [[1.0, 2.0, 0.0, 0.5], [1.0, 0.5, 3.0, 0.0]])


def _chi_exact(p: AbstractPhaseFunction, n: int):
    """The Legendre moments each phase function should have, from its parameters."""
    if isinstance(p, Isotropic):
        return np.eye(n)[0]
    if isinstance(p, Rayleigh):
        gam = float(p.depolarization) / (2 - float(p.depolarization))
        chi = np.zeros(n)
        chi[0], chi[2] = 1.0, (1 - gam) / (10 * (1 + 2 * gam))
        return chi
    if isinstance(p, HenyeyGreenstein):
        return float(p.g) ** np.arange(n)
    if isinstance(p, DoubleHG):
        w = float(p.w)
        return w * float(p.g1) ** np.arange(n) + (1 - w) * float(p.g2) ** np.arange(n)
    raise AssertionError(type(p))


@eqx.filter_jit
def _call(p, method, mu):
    return getattr(p, method)(mu)


def _f(p, method="eval"):
    """``p.eval`` (or ``p.pdf``) as a NumPy function of mu, evaluated in the default dtype."""
    return lambda mu: np.asarray(_call(p, method, jnp.asarray(mu, dtype=jnp.result_type(float))),
                                 dtype=float)


def _tol(p):
    """float64: 1e-10 as required. float32: eval is good to a few ulp, but the quadrature nodes
    are rounded to float32 (spacing 6e-8 near |mu| = 1) while the peak of HG(+-0.99) is only
    ~5e-5 wide, which limits the check to ~4e-5 there."""
    return 1e-10 if X64 else 1e-4


# ---------------------------------------------------------------------------------- quadrature


@pytest.mark.parametrize("name", IDS)
def test_normalised_over_sphere(name):
    p = CASES[name]
    assert abs(ref.sphere_integral(_f(p)) - 1.0) < _tol(p)
    assert abs(ref.sphere_integral(_f(p, "pdf")) - 1.0) < _tol(p)


@pytest.mark.parametrize("name", IDS)
def test_mean_cosine_by_quadrature(name):
    p = CASES[name]
    f = _f(p)
    mean_mu = ref.sphere_integral(lambda mu: mu * f(mu))
    assert abs(mean_mu - float(p.mean_cosine)) < _tol(p)
    assert abs(float(p.legendre(2)[1]) - float(p.mean_cosine)) == 0.0
    if isinstance(p, HenyeyGreenstein):
        assert abs(mean_mu - float(p.g)) < _tol(p)


@pytest.mark.parametrize("name", IDS)
def test_legendre_moments_match_quadrature(name):
    p = CASES[name]
    n = 17  # l = 0..16
    chi = np.asarray(p.legendre(n))
    assert chi.shape == (n,)
    np.testing.assert_allclose(chi, ref.legendre_moments(_f(p), n), rtol=0, atol=_tol(p))
    if not isinstance(p, Mixture):
        np.testing.assert_allclose(chi, _chi_exact(p, n), rtol=0, atol=1e-14 if X64 else 1e-6)
    else:
        want = sum(float(w) * _chi_exact(c, n) for w, c in zip(p.weights, p.components,
                                                              strict=True))
        np.testing.assert_allclose(chi, want, rtol=0, atol=1e-14 if X64 else 1e-6)
    assert np.asarray(p.legendre(1)).shape == (1,)


def test_mixture_with_per_wavelength_weights():
    p = MIX2D
    w = np.array([[1.0, 2.0, 0.0, 0.5], [1.0, 0.5, 3.0, 0.0]])
    wn = w / w.sum(0)
    np.testing.assert_allclose(p.weights, wn, rtol=1e-12 if X64 else 1e-6)
    assert p.eval(0.3).shape == (4,)
    assert p.eval(jnp.zeros((5, 2))).shape == (5, 2, 4)
    tol = _tol(p)
    np.testing.assert_allclose(ref.sphere_integral(_f(p)), np.ones(4), atol=tol, rtol=0)
    chi = np.asarray(p.legendre(9))
    assert chi.shape == (4, 9)
    for j in range(4):
        fj = lambda mu, j=j: _f(p)(mu)[:, j]  # noqa: E731
        np.testing.assert_allclose(chi[j], ref.legendre_moments(fj, 9), atol=tol, rtol=0)
        assert abs(float(p.mean_cosine[j]) - wn[0, j] * 0.85) < (1e-12 if X64 else 1e-6)
    # pdf: the density actually sampled, with the wavelength-averaged weights
    wbar = wn.mean(axis=1)
    mu = jnp.linspace(-1, 1, 7)
    want = wbar[0] * HenyeyGreenstein(0.85).eval(mu) + wbar[1] * Rayleigh(0.03).eval(mu)
    np.testing.assert_allclose(p.pdf(mu), want, rtol=1e-12 if X64 else 1e-5)
    # a column of zeros gets equal weights, not NaN
    z = Mixture((Isotropic(), HenyeyGreenstein(0.5)), [[0.0, 1.0], [0.0, 3.0]])
    np.testing.assert_allclose(z.weights, [[0.5, 0.25], [0.5, 0.75]])


def test_nested_mixture_is_flattened_exactly():
    inner = Mixture((HenyeyGreenstein(0.6), Rayleigh()), [[1.0, 3.0], [1.0, 1.0]])
    outer = Mixture((inner, Isotropic()), [[2.0, 1.0], [2.0, 3.0]])
    assert len(outer.components) == 3 and outer.weights.shape == (3, 2)
    mu = jnp.linspace(-1, 1, 5)
    want = 0.5 * inner.eval(mu) + 0.5 / (4 * np.pi) * jnp.ones((5, 1))
    want = want.at[:, 1].set(0.25 * inner.eval(mu)[:, 1] + 0.75 / (4 * np.pi))
    np.testing.assert_allclose(outer.eval(mu), want, rtol=1e-12 if X64 else 1e-5)


def test_mix_returns_single_phase_unchanged():
    hg = HenyeyGreenstein(0.3)
    assert mix([hg], jnp.ones((1, 3))) is hg
    m = mix((hg, Isotropic()), [1.0, 1.0])
    assert isinstance(m, Mixture)
    np.testing.assert_allclose(m.eval(0.2), 0.5 * hg.eval(0.2) + 0.5 / (4 * np.pi))


# ---------------------------------------------------------------------------------- sampling

N_SAMPLES = 200_000
N_BINS = 50


def _equal_probability_edges(f, n_bins):
    """Bin edges with ~equal probability, from the quadrature CDF of eval (not from the sampler),
    clustered where the density peaks."""
    mu, w = ref.graded_gauss_legendre(16)
    cdf = np.concatenate([[0.0], np.cumsum(2 * np.pi * w * f(mu))])
    cdf = cdf / cdf[-1]
    x = np.concatenate([[-1.0], mu])
    edges = np.interp(np.linspace(0, 1, n_bins + 1), cdf, x)
    edges[0], edges[-1] = -1.0, 1.0
    return np.unique(edges)


@eqx.filter_jit
def _sample_cosines(p, keys, axis):
    dirs, pdfs = jax.vmap(lambda k: p.sample(k, axis))(keys)
    return dirs, pdfs


def _chi_square_pvalue(p, pdf_fn, seed):
    axis = jnp.asarray([0.48, -0.6, 0.64])  # unit, not along a coordinate axis
    keys = jax.random.split(jax.random.key(seed), N_SAMPLES)
    dirs, _ = _sample_cosines(p, keys, axis)
    mu = np.clip(np.asarray(dirs @ axis, dtype=float), -1, 1)
    edges = _equal_probability_edges(pdf_fn, N_BINS)
    probs = ref.bin_integrals(pdf_fn, edges)
    probs = probs / probs.sum()  # removes the ~1e-13 quadrature error (float32: ~1e-6)
    counts = np.histogram(mu, bins=edges)[0]
    expected = N_SAMPLES * probs
    assert expected.min() > 5  # chi-square approximation valid
    chi2 = np.sum((counts - expected) ** 2 / expected)
    return stats.chi2.sf(chi2, len(counts) - 1)


@pytest.mark.parametrize("name", IDS)
def test_sampling_chi_square(name):
    """sample() against the exact binned probabilities (quadrature of eval over ~50 bins of equal
    expected probability); N = 200000, fixed seed. A correct sampler gives p ~ U(0, 1); the test
    fails at p < 1e-3 (a 0.1 % false alarm rate for a correct sampler, but fixed keys make the
    outcome deterministic)."""
    p = CASES[name]
    assert _chi_square_pvalue(p, _f(p), seed=IDS.index(name)) > 1e-3


def test_sampling_chi_square_per_wavelength_mixture_uses_pdf():
    assert _chi_square_pvalue(MIX2D, _f(MIX2D, "pdf"), seed=99) > 1e-3


@eqx.filter_jit
def _directions_and_cosines(p, keys, axis):
    dirs, pdfs = jax.vmap(lambda k: p.sample(k, axis))(keys)
    # the base class draws u from the first half of the split key
    u = jax.vmap(lambda k: jax.random.uniform(jax.random.split(k)[0], dtype=axis.dtype))(keys)
    mu = jax.vmap(p.sample_cos_theta)(u)
    return dirs, pdfs, mu, jax.vmap(p.pdf)(mu)


@pytest.mark.parametrize("name", ["isotropic", "rayleigh_0.0279", "hg_0.99", "double_hg"])
def test_sample_direction_is_unit_with_right_cosine(name):
    p = CASES[name]
    axis = jnp.asarray([0.0, 0.6, -0.8])
    keys = jax.random.split(jax.random.key(3), 64)
    dirs, pdfs, mu, pdf_mu = _directions_and_cosines(p, keys, axis)
    tol = 1e-12 if X64 else 2e-6
    np.testing.assert_allclose(jnp.linalg.norm(dirs, axis=1), 1.0, atol=tol)
    np.testing.assert_allclose(dirs @ axis, mu, atol=tol if X64 else 5e-6)
    np.testing.assert_allclose(pdfs, pdf_mu, rtol=1e-12 if X64 else 1e-5)


def _cdf(p, mu):
    if isinstance(p, HenyeyGreenstein):
        return ref.hg_cdf(float(p.g), mu)
    if isinstance(p, Rayleigh):
        return ref.rayleigh_cdf(float(p.depolarization), mu)
    return 0.5 * (1 + mu)


@pytest.mark.parametrize("name", [n for n in IDS if n not in ("mixture", "double_hg")])
def test_inverse_cdf_property(name):
    """sample_cos_theta(CDF(mu)) == mu, with the closed-form CDFs of tests/references.py."""
    p = CASES[name]
    mu = np.concatenate([np.linspace(-1, 1, 41), [-1 + 1e-6, 1 - 1e-6, 1 - 1e-9]])
    u = _cdf(p, mu)
    got = np.asarray(_call(p, "sample_cos_theta", jnp.asarray(u)), dtype=float)
    # d mu / d u = 1 / (2 pi p(mu)): the error of mu is the error of u magnified by it
    scale = 1.0 / (2 * np.pi * _f(p)(mu))
    eps = np.finfo(np.result_type(float) if X64 else np.float32).eps
    np.testing.assert_array_less(np.abs(got - mu), 64 * eps * (1 + scale))


@pytest.mark.parametrize("name", ["mixture", "double_hg"])
def test_mixture_inverse_cdf_property(name):
    """One uniform, split into consecutive intervals of length w_k: on interval k the sampler
    is component k's inverse CDF of the rescaled uniform, so CDF_k(sample(u)) == local u."""
    p = CASES[name]
    if name == "mixture":
        w = np.asarray(p.weights)
        cdfs = [lambda m: ref.hg_cdf(0.8, m), lambda m: ref.rayleigh_cdf(0.03, m),
                lambda m: 0.5 * (1 + m)]
    else:
        w = np.array([float(p.w), 1 - float(p.w)])
        cdfs = [lambda m: ref.hg_cdf(float(p.g1), m), lambda m: ref.hg_cdf(float(p.g2), m)]
    edges = np.cumsum(w)[:-1]
    u = np.linspace(0, 1, 201)[1:-1]
    u = u[np.min(np.abs(u[:, None] - edges[None, :]), axis=1) > 1e-5]  # rounding picks a side
    got = np.asarray(eqx.filter_jit(lambda q, x: jax.vmap(q.sample_cos_theta)(x))(p, u))
    k = np.searchsorted(edges, u, side="right")
    lo = np.concatenate([[0.0], edges])[k]
    local_u = (u - lo) / w[k]
    back = np.choose(k, [c(got) for c in cdfs])
    np.testing.assert_allclose(back, local_u, atol=1e-12 if X64 else 1e-5)


def test_hg_sampling_formula_equals_textbook_and_polynomial():
    """The factored inverse CDF equals the textbook one and the polynomial (no 1/g) one."""
    u = np.linspace(0, 1, 101)
    for g in [-0.9, -0.3, 0.2, 0.7, 0.95]:
        got = np.asarray(HenyeyGreenstein(g).sample_cos_theta(jnp.asarray(u)))
        np.testing.assert_allclose(got, ref.hg_inverse_cdf_textbook(g, u),
                                   atol=1e-12 if X64 else 2e-5)
        np.testing.assert_allclose(got, np.clip(ref.hg_inverse_cdf_polynomial(g, u), -1, 1),
                                   atol=1e-12 if X64 else 2e-5)
    np.testing.assert_allclose(HenyeyGreenstein(0.0).sample_cos_theta(jnp.asarray(u)), 2 * u - 1,
                               atol=1e-15 if X64 else 1e-7)


def test_hg_sampling_accurate_near_g_one_in_float32():
    """In float32 the factored form keeps ~1e-7 absolute accuracy at g = 0.99 (the polynomial
    form loses ~1e-3 to cancellation in its numerator at small u)."""
    g = 0.99
    u32 = np.float32([1e-6, 1e-4, 1e-2, 0.3, 0.9])
    got = np.asarray(HenyeyGreenstein(jnp.float32(g)).sample_cos_theta(jnp.asarray(u32)))
    g32 = float(np.float32(g))
    want = ref.hg_inverse_cdf_textbook(g32, u32.astype(float))  # float64 reference
    np.testing.assert_allclose(got, want, atol=3e-7 if got.dtype == np.float32 else 1e-12)


# ---------------------------------------------------------------------------------- gradients


def _hg_ev(g, mu):
    return HenyeyGreenstein(g).eval(mu)


def _hg_sa(g, u):
    return HenyeyGreenstein(g).sample_cos_theta(u)


_ev_v, _sa_v = jax.jit(jax.vmap(_hg_ev, (None, 0))), jax.jit(jax.vmap(_hg_sa, (None, 0)))
_dev_v = jax.jit(jax.vmap(jax.grad(_hg_ev), (None, 0)))
_dsa_v = jax.jit(jax.vmap(jax.grad(_hg_sa), (None, 0)))


@pytest.mark.parametrize("g", G_VALUES)
def test_hg_gradients_finite_and_match_finite_differences(g):
    mus = jnp.asarray([-1.0, -0.3, 0.0, 0.5, 0.999, 1.0])
    us = jnp.asarray([0.0, 1e-6, 0.25, 0.5, 0.75, 1.0 - 1e-6])
    g0 = jnp.asarray(g, dtype=mus.dtype)
    ev_v, sa_v = _ev_v, _sa_v
    de = _dev_v(g0, mus)
    ds = _dsa_v(g0, us)
    assert np.all(np.isfinite(de)) and np.all(np.isfinite(ds))
    if X64:
        h = 1e-6 * (1 - abs(g)) if abs(g) > 0.5 else 1e-6
        fd = (ev_v(g0 + h, mus) - ev_v(g0 - h, mus)) / (2 * h)
        np.testing.assert_allclose(de, fd, rtol=1e-6, atol=1e-9)
        fds = (sa_v(g0 + h, us) - sa_v(g0 - h, us)) / (2 * h)
        interior = np.asarray((us > 0) & (us < 1))  # the clip to [-1, 1] binds at u = 0, 1
        np.testing.assert_allclose(np.asarray(ds)[interior], np.asarray(fds)[interior],
                                   rtol=1e-5, atol=1e-8)


@pytest.mark.skipif(not X64, reason="finite-difference gradient checks need float64")
def test_gradients_check_grads_rayleigh_double_hg_mixture():
    mu, u = jnp.asarray(0.3), jnp.asarray(0.37)

    @jax.jit
    def f(r, a, b, w, wm):  # every parameter at once: one compilation per mode
        dhg, m = DoubleHG(a, b, w), Mixture((HenyeyGreenstein(a), Rayleigh(r)), wm)
        return jnp.stack([Rayleigh(r).eval(mu), Rayleigh(r).sample_cos_theta(u), dhg.eval(mu),
                          dhg.sample_cos_theta(u), m.eval(mu), m.sample_cos_theta(u)])

    args = (jnp.asarray(0.03), jnp.asarray(0.8), jnp.asarray(-0.2), jnp.asarray(0.6),
            jnp.asarray([0.3, 0.9]))
    check_grads(f, args, order=1, modes=("fwd", "rev"))


def test_gradients_finite_at_parameter_edges():
    u = jnp.asarray([0.0, 0.3, 0.5, 0.999999, 1.0])
    dhg = jax.jit(jax.vmap(jax.grad(lambda w_, u_: DoubleHG(0.9, -0.5, w_).sample_cos_theta(u_)),
                           (None, 0)))
    for w in [0.0, 1.0]:
        assert np.all(np.isfinite(dhg(jnp.asarray(w), u)))
    mixed = lambda w_, u_: Mixture((HenyeyGreenstein(0.9), Isotropic()), w_).sample_cos_theta(u_)  # noqa: E731
    gm = jax.jit(jax.vmap(jax.grad(mixed), (None, 0)))(jnp.asarray([0.0, 1.0]), u)
    assert np.all(np.isfinite(gm))
    gz = jax.jit(jax.grad(lambda w_: Mixture((HenyeyGreenstein(0.9), Isotropic()),
                                             w_).eval(0.5).sum()))(jnp.zeros(2))
    assert np.all(np.isfinite(gz))
    gr = jax.jit(jax.grad(lambda r: Rayleigh(r).sample_cos_theta(0.5)))(jnp.asarray(0.0))
    assert np.isfinite(gr)


# ---------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("g", [1.0, -1.5, float("nan")])
def test_hg_rejects_g_outside_open_interval(g):
    with pytest.raises(ValueError, match=r"HenyeyGreenstein\.g"):
        HenyeyGreenstein(g)


def test_bad_parameters_named():
    with pytest.raises(ValueError, match=r"Rayleigh\.depolarization=1\.2.*\[0\.0, 1\.0\)"):
        Rayleigh(1.2)
    with pytest.raises(ValueError, match=r"DoubleHG\.w=1\.5.*\[0\.0, 1\.0\]"):
        DoubleHG(0.5, -0.5, 1.5)
    with pytest.raises(ValueError, match=r"DoubleHG\.g2"):
        DoubleHG(0.5, -1.0, 0.5)
    with pytest.raises(ValueError, match=r"Mixture\.weights=.*-0\.5.*>= 0"):
        Mixture((Isotropic(), Rayleigh()), [1.0, -0.5])
    with pytest.raises(ValueError, match=r"Mixture\.weights has shape \(3,\)"):
        Mixture((Isotropic(), Rayleigh()), [1.0, 1.0, 1.0])
    with pytest.raises(TypeError, match=r"Mixture\.components\[1\]"):
        Mixture((Isotropic(), 0.5), [1.0, 1.0])
    with pytest.raises(ValueError, match=r"Rayleigh\.king_factor"):
        Rayleigh.from_king_factor(0.9)


def test_traced_bad_g_reported_by_name():
    with pytest.raises(Exception, match=r"HenyeyGreenstein\.g"):
        jax.jit(lambda g: HenyeyGreenstein(g).eval(0.0))(jnp.asarray(1.2)).block_until_ready()


def test_rayleigh_from_king_factor():
    f = 1.0488
    r = Rayleigh.from_king_factor(f)
    rho = float(r.depolarization)
    assert abs((6 + 3 * rho) / (6 - 7 * rho) - f) < (1e-12 if X64 else 1e-6)
    assert float(Rayleigh.from_king_factor(1.0).depolarization) == 0.0


# ---------------------------------------------------------------------------------- transforms


@eqx.filter_jit
def _transformed(p, mu, u):
    """jit of vmap / grad of every method (one compilation per phase-function class)."""
    return (jax.vmap(p.eval)(mu), jax.vmap(p.sample_cos_theta)(u), jax.vmap(jax.grad(p.eval))(mu),
            jax.vmap(jax.grad(p.sample_cos_theta))(jnp.clip(u, 0.01, 0.99)), p.legendre(5),
            jax.vmap(p.pdf)(mu))


@pytest.mark.parametrize("name", ["isotropic", "rayleigh_0.0279", "hg_0.5", "double_hg",
                                  "mixture"])
def test_jit_vmap_grad_smoke(name):
    p = CASES[name]
    mu = jnp.linspace(-1, 1, 9)
    u = jnp.linspace(0, 1, 9)
    ev, sa, dmu, du, chi, pdf = _transformed(p, mu, u)
    tol = 1e-12 if X64 else 1e-6
    np.testing.assert_allclose(ev, _f(p)(np.asarray(mu)), rtol=tol)
    np.testing.assert_allclose(pdf, ev, rtol=tol)
    np.testing.assert_allclose(sa, _call(p, "sample_cos_theta", u), atol=tol)
    assert np.all(np.isfinite(dmu))
    assert np.all(np.isfinite(du)) and np.all(np.asarray(du) >= 0)  # the inverse CDF is monotone
    assert chi.shape == (5,)


def test_vmap_over_parameters():
    gs = jnp.asarray([-0.9, 0.0, 0.6])
    vals = jax.jit(jax.vmap(lambda g: HenyeyGreenstein(g).eval(0.2)))(gs)
    np.testing.assert_allclose(vals, [HenyeyGreenstein(float(g)).eval(0.2) for g in gs],
                               rtol=1e-12 if X64 else 1e-6)
    chis = jax.jit(jax.vmap(lambda g: HenyeyGreenstein(g).legendre(3)))(gs)
    np.testing.assert_allclose(chis[:, 1], gs)
    rs = jax.jit(jax.vmap(lambda r: Rayleigh(r).sample_cos_theta(0.8)))(
        jnp.asarray([0.0, 0.03, 0.5]))
    assert rs.shape == (3,)
    batched = eqx.filter_jit(jax.vmap(lambda w: DoubleHG(0.7, -0.2, w)))(jnp.asarray([0.1, 0.9]))
    assert eqx.filter_jit(jax.vmap(lambda q: q.eval(0.3)))(batched).shape == (2,)
