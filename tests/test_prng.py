"""The written-out Threefry: the same function as jax.random's, its own stream per seed under vmap,
and noise with the right distributions."""

import jax
import jax.extend.random as jax_prng
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from riskmarl import prng


def test_known_answers_of_threefry_2x32_20():
    """Random123's known-answer vectors (key, counter) -> output."""
    for key, ctr, out in [
        ((0, 0), (0, 0), (0x6B200159, 0x99BA4EFE)),
        ((0xFFFFFFFF, 0xFFFFFFFF), (0xFFFFFFFF, 0xFFFFFFFF), (0x1CB996FC, 0xBB002BE7)),
        ((0x13198A2E, 0x03707344), (0x243F6A88, 0x85A308D3), (0xC4923A9C, 0x483DF7A0)),
    ]:
        got = jax_prng.threefry_2x32(jnp.array(key, jnp.uint32), jnp.array(ctr, jnp.uint32))
        assert [int(x) for x in got] == list(out)  # the reference itself
    # ours: word i is the first word of jax's threefry on the counter block (i, 0), for any key
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        n = 1001
        counters = jnp.concatenate([jnp.arange(n, dtype=jnp.uint32), jnp.zeros(n, jnp.uint32)])
        want = jax_prng.threefry_2x32(key, counters)[:n]
        np.testing.assert_array_equal(np.asarray(jax.jit(prng.threefry_bits, static_argnums=1)(key, n)), np.asarray(want))


def test_a_longer_draw_begins_with_a_shorter_one():
    key = jax.random.PRNGKey(3)
    long, short = prng.gumbel(key, (50, 2, 5), jnp.float32), prng.gumbel(key, (25, 2, 5), jnp.float32)
    np.testing.assert_array_equal(np.asarray(long[:25]), np.asarray(short))
    np.testing.assert_array_equal(np.asarray(prng.threefry_bits(key, 7)), np.asarray(prng.threefry_bits(key, 8))[:7])


def test_vmap_over_seeds_gives_each_seed_its_own_stream():
    keys = jax.random.split(jax.random.PRNGKey(7), 4)
    batched = jax.jit(jax.vmap(lambda k: prng.gumbel(k, (64, 5), jnp.float32)))(keys)
    for i in range(4):
        np.testing.assert_array_equal(np.asarray(batched[i]), np.asarray(prng.gumbel(keys[i], (64, 5), jnp.float32)))
    assert not np.allclose(batched[0], batched[1])


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_noise_distributions(dtype):
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        pytest.skip("float64 needs JAX's x64 mode")
    key = jax.random.PRNGKey(0)
    n = 200_000
    u = np.asarray(prng.uniform(key, (n,), dtype), np.float64)
    assert u.min() > 0 and u.max() < 1
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    g = np.asarray(prng.gumbel(jax.random.fold_in(key, 1), (n,), dtype), np.float64)
    assert stats.kstest(g, "gumbel_r").pvalue > 1e-3
    z = np.asarray(prng.normal(jax.random.fold_in(key, 2), (n,), dtype), np.float64)
    assert np.all(np.isfinite(z))
    assert stats.kstest(z, "norm").pvalue > 1e-3


@pytest.mark.parametrize("word", [0, 0xFFFFFFFF])
def test_extreme_words_give_finite_noise(monkeypatch, word):
    """All-zero and all-one words (u = tiny and u just below 1) give finite noise."""
    monkeypatch.setattr(prng, "threefry_bits", lambda key, n: jnp.full((n,), word, jnp.uint32))
    key = jax.random.PRNGKey(0)
    for draw in (prng.uniform, prng.gumbel, prng.normal):
        x = np.asarray(draw(key, (4,), jnp.float32))
        assert np.all(np.isfinite(x)), draw.__name__


@pytest.mark.parametrize("seed", [0, 1, 12345])
def test_keys_indices_and_start_state_draws_are_jax_randoms(seed):
    """The written-out draws give jax.random's values bit for bit, so the program's results do not
    depend on which of the two draws them."""
    assert jax.config.jax_threefry_partitionable, "jax.random's default stream"
    key = jax.random.PRNGKey(seed)
    for n in (1, 2, 3, 6, 100):
        np.testing.assert_array_equal(np.asarray(prng.split(key, n)), np.asarray(jax.random.split(key, n)))
    for data in (0, 1, 2, 7, 2**31 + 5):
        np.testing.assert_array_equal(np.asarray(prng.fold_in(key, data)), np.asarray(jax.random.fold_in(key, data)))
    for maxval in (1, 7, 1000, 25_600, 1_000_000, 2**31 - 1):
        np.testing.assert_array_equal(np.asarray(jax.jit(lambda k, m: prng.randint(k, (1024,), m))(key, maxval)),
                                      np.asarray(jax.random.randint(key, (1024,), 0, maxval)))
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    for shape, lo, hi in [((6, 2), -1.0, 1.0), ((1000,), 0.0, 1.0), ((), 0.0, 1.0)]:
        np.testing.assert_array_equal(np.asarray(prng.uniform_range(key, shape, dtype, lo, hi)),
                                      np.asarray(jax.random.uniform(key, shape, dtype, lo, hi)))
    for k in jax.random.split(key, 20):
        assert bool(prng.bernoulli(k, dtype)) == bool(jax.random.bernoulli(k))
    batched = jax.vmap(lambda k: prng.randint(k, (16,), 100))(jax.random.split(key, 3))
    for i, k in enumerate(jax.random.split(key, 3)):
        np.testing.assert_array_equal(np.asarray(batched[i]), np.asarray(jax.random.randint(k, (16,), 0, 100)))
