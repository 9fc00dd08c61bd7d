"""Bulk noise for the training program: jax.random's Threefry-2x32-20, written out.

On CPU, JAX lowers its threefry as a rolled loop of five steps, each a pass over the
whole block with copies in between; a block of Gumbel noise then costs about ten times
what the same 20 rounds cost as one fused elementwise kernel (measured: 8 seeds x 10,240
draws, 1.5 ms vs 0.12 ms). The behaviour noise is the largest non-matmul cost of an
update, so it is drawn here. Keys are ordinary ``jax.random`` keys, so ``vmap`` over
seeds keeps each seed's stream its own, which ``lax.rng_bit_generator`` does not (its
batching rule draws every batch member from the first key).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))  # Threefry-2x32 (Salmon et al. 2011)
KEY_PARITY = 0x1BD11BDA


def threefry_bits(key: jax.Array, n: int) -> jax.Array:
    """``n`` uint32 words: word i is the first word of Threefry-2x32-20 of ``key`` on the
    counter block (i, 0). One block per word costs twice the arithmetic of using both words,
    but stays a purely elementwise kernel (measured faster), and a longer draw begins with a
    shorter one (a rollout of more steps starts with the same noise)."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    ks = (key[0], key[1], key[0] ^ key[1] ^ jnp.uint32(KEY_PARITY))
    x0 = jnp.arange(n, dtype=jnp.uint32) + ks[0]
    x1 = jnp.zeros((n,), jnp.uint32) + ks[1]
    for i in range(5):
        for r in ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = (x1 << r) | (x1 >> (32 - r))
            x1 = x1 ^ x0
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + jnp.uint32(i + 1)
    return x0


def uniform(key: jax.Array, shape: tuple[int, ...], dtype) -> jax.Array:
    """Uniform floats in [tiny, 1) from the mantissa bits, as ``jax.random.uniform``."""
    n = math.prod(shape)
    if jnp.dtype(dtype) == jnp.float64:
        w = threefry_bits(key, 2 * n).astype(jnp.uint64).reshape(n, 2)
        bits, nmant, one = (w[:, 0] << 32) | w[:, 1], 52, jnp.uint64(0x3FF0000000000000)
    else:
        bits, nmant, one = threefry_bits(key, n), 23, jnp.uint32(0x3F800000)
    floats = jax.lax.bitcast_convert_type((bits >> (bits.dtype.itemsize * 8 - nmant)) | one, dtype) - 1.0
    return jnp.maximum(floats, jnp.finfo(dtype).tiny).reshape(shape)


def gumbel(key: jax.Array, shape: tuple[int, ...], dtype) -> jax.Array:
    """Standard Gumbel noise, -log(-log u)."""
    return -jnp.log(-jnp.log(uniform(key, shape, dtype)))


def normal(key: jax.Array, shape: tuple[int, ...], dtype) -> jax.Array:
    """Standard normal noise by the inverse CDF, sqrt(2) erfinv(2u - 1), 2u - 1 kept inside (-1, 1)."""
    lo = jnp.nextafter(jnp.asarray(-1.0, dtype), jnp.asarray(0.0, dtype))
    x = jnp.maximum(2.0 * uniform(key, shape, dtype) - 1.0, lo)
    return jnp.sqrt(jnp.asarray(2.0, dtype)) * jax.scipy.special.erfinv(x)
