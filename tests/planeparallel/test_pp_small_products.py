"""The solver's small batched products (``_solver._mm`` / ``_mv``: broadcast-multiply-sums where
XLA:CPU's batched dot is slow) equal ``@`` in value and derivative, on both sides of the size
rule, with broadcast batch dimensions and under vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pmastro.planeparallel import _solver as S

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64,
                                reason="the 1e-13 comparison needs float64")

# (a shape, b shape): 4 x 4 and 4 x 8 blocks (broadcast form), 8 x 8 and 16-deep (``@``), a
# batch broadcast against an unbatched matrix, and 2-D operands
SHAPES = [((40, 4, 4), (40, 4, 4)), ((40, 4, 8), (40, 8, 8)), ((40, 8, 4), (40, 4, 2)),
          ((40, 8, 8), (40, 8, 8)), ((3, 16, 16), (3, 16, 1)), ((4, 4), (40, 4, 4)),
          ((5, 4, 4), (4, 1)), ((4, 8), (8, 8))]


@pytest.mark.parametrize("sa,sb", SHAPES)
def test_mm_equals_matmul_with_its_derivative(sa, sb):
    rng = np.random.default_rng(1)
    a, b = jnp.asarray(rng.standard_normal(sa)), jnp.asarray(rng.standard_normal(sb))
    np.testing.assert_allclose(S._mm(a, b), np.asarray(a) @ np.asarray(b), rtol=1e-13,
                               atol=1e-13)
    w = jnp.asarray(rng.standard_normal(np.broadcast_shapes(sa[:-2], sb[:-2]) + (sa[-2], sb[-1])))
    ga = jax.grad(lambda x, y: jnp.sum(w * S._mm(x, y)), argnums=(0, 1))(a, b)
    gr = jax.grad(lambda x, y: jnp.sum(w * (x @ y)), argnums=(0, 1))(a, b)
    for g, r in zip(ga, gr, strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [4, 8, 16])
def test_mv_equals_matvec_and_vmaps(n):
    rng = np.random.default_rng(2)
    a = jnp.asarray(rng.standard_normal((6, 40, n, n)))
    x = jnp.asarray(rng.standard_normal((6, 40, n)))
    ref = np.einsum("mlik,mlk->mli", np.asarray(a), np.asarray(x))
    np.testing.assert_allclose(S._mv(a, x), ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(jax.vmap(S._mv)(a, x), ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(jax.vmap(S._mm)(a, x[..., None])[..., 0], ref, rtol=1e-13,
                               atol=1e-13)


def test_size_rule_covers_the_nstr_8_blocks_only():
    """The broadcast form is taken for products with a dimension of 4 (nstr = 8 blocks) up to
    512 multiplications, not for the 8 x 8 and larger blocks of nstr >= 16."""
    assert S._small(4, 4, 4) and S._small(4, 8, 8) and S._small(8, 4, 8)
    assert not S._small(8, 8, 8) and not S._small(16, 16, 1) and not S._small(4, 8, 32)


def test_float32_keeps_matmul_bit_for_bit():
    """float32 takes ``@`` for every product (its conservative-layer gradient is
    rounding-limited: tests/planeparallel/test_pp_float32.py)."""
    rng = np.random.default_rng(3)
    a = jnp.asarray(rng.standard_normal((40, 4, 4)), jnp.float32)
    b = jnp.asarray(rng.standard_normal((40, 4, 4)), jnp.float32)
    assert not S._small(4, 4, 4, dtype=jnp.float32)
    np.testing.assert_array_equal(S._mm(a, b), a @ b)
