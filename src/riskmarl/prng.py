"""jax.random's Threefry-2x32-20 written out, for the training program's random numbers.

On CPU, JAX lowers its threefry as a rolled loop of five steps, each a pass over the
whole block with copies in between; a block of Gumbel noise then costs about ten times
what the same 20 rounds cost as one fused elementwise kernel (measured: 8 seeds x 10,240
draws, 1.5 ms vs 0.12 ms), and a loop's fixed cost dominates the small draws of a round
(its key splits, replay indices and start states: 8 seeds of a split into 6 keys and 1,024
indices, 235 us vs 39 us). Keys are ordinary ``jax.random`` keys, so ``vmap`` over seeds
keeps each seed's stream its own, which ``lax.rng_bit_generator`` does not (its batching
rule draws every batch member from the first key).

``split``, ``fold_in``, ``randint``, ``uniform_range`` and ``bernoulli`` give jax.random's
values bit for bit (with its default ``jax_threefry_partitionable``; tests/test_prng.py);
``uniform``, ``gumbel`` and ``normal`` draw the behaviour noise from a stream of their own.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))  # Threefry-2x32 (Salmon et al. 2011)
KEY_PARITY = 0x1BD11BDA


def _key_data(key: jax.Array) -> jax.Array:
    return jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key


def threefry_2x32(key: jax.Array, x0: jax.Array, x1: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Threefry-2x32-20 of ``key`` (raw, (2,) uint32) on the counter blocks (x0, x1), elementwise:
    both output words."""
    ks = (key[0], key[1], key[0] ^ key[1] ^ jnp.uint32(KEY_PARITY))
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for i in range(5):
        for r in ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = (x1 << r) | (x1 >> (32 - r))
            x1 = x1 ^ x0
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + jnp.uint32(i + 1)
    return x0, x1


def threefry_bits(key: jax.Array, n: int) -> jax.Array:
    """``n`` uint32 words: word i is the first word of Threefry-2x32-20 of ``key`` on the
    counter block (i, 0). One block per word costs twice the arithmetic of using both words,
    but stays a purely elementwise kernel (measured faster), and a longer draw begins with a
    shorter one (a rollout of more steps starts with the same noise)."""
    return threefry_2x32(_key_data(key), jnp.arange(n, dtype=jnp.uint32), jnp.zeros((n,), jnp.uint32))[0]


def _blocks(key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """Both words of the counter blocks (0, i), i < n: jax.random's for splits and bits."""
    return threefry_2x32(_key_data(key), jnp.zeros((n,), jnp.uint32), jnp.arange(n, dtype=jnp.uint32))


def split(key: jax.Array, n: int = 2) -> jax.Array:
    """``jax.random.split(key, n)``, (n, 2)."""
    return jnp.stack(_blocks(key, n), axis=-1)


def fold_in(key: jax.Array, data: int) -> jax.Array:
    """``jax.random.fold_in(key, data)``."""
    k = _key_data(key)
    return jnp.concatenate(threefry_2x32(k, jnp.zeros((1,), jnp.uint32), jnp.full((1,), data, jnp.uint32)))


def _bits(key: jax.Array, shape: tuple[int, ...], width: int) -> jax.Array:
    """jax.random's random bits of ``width`` 32 or 64."""
    y0, y1 = _blocks(key, math.prod(shape))
    if width == 64:
        return ((y0.astype(jnp.uint64) << 32) | y1.astype(jnp.uint64)).reshape(shape)
    return (y0 ^ y1).reshape(shape)


def _unit_floats(bits: jax.Array, dtype) -> jax.Array:
    """Floats in [0, 1) from the high bits of unsigned words as wide as ``dtype``: those bits as
    the mantissa of a number in [1, 2), minus 1 (jax.random's mapping)."""
    width, nmant = jnp.dtype(dtype).itemsize * 8, jnp.finfo(dtype).nmant
    one = jnp.asarray(jnp.array(1.0, dtype).view(bits.dtype))
    return jax.lax.bitcast_convert_type((bits >> (width - nmant)) | one, dtype) - jnp.asarray(1.0, dtype)


def randint(key: jax.Array, shape: tuple[int, ...], maxval: jax.Array) -> jax.Array:
    """``jax.random.randint(key, shape, 0, maxval)`` in the default integer dtype, for 0 < maxval."""
    dtype = jax.dtypes.canonicalize_dtype(int)
    width = jnp.dtype(dtype).itemsize * 8
    unsigned = jnp.uint64 if width == 64 else jnp.uint32
    k1, k2 = split(key)
    higher, lower = _bits(k1, shape, width), _bits(k2, shape, width)
    span = jnp.maximum(jnp.asarray(maxval, dtype), 1).astype(unsigned)
    multiplier = jnp.asarray(2 ** (width // 2), unsigned) % span
    multiplier = (multiplier * multiplier) % span
    return (((higher % span) * multiplier + lower % span) % span).astype(dtype)


def uniform_range(key: jax.Array, shape: tuple[int, ...], dtype, minval: float = 0.0, maxval: float = 1.0) -> jax.Array:
    """``jax.random.uniform(key, shape, dtype, minval, maxval)`` for float32 or float64."""
    floats = _unit_floats(_bits(key, shape, jnp.dtype(dtype).itemsize * 8), dtype)
    lo, hi = jnp.asarray(minval, dtype), jnp.asarray(maxval, dtype)
    return jnp.maximum(lo, floats * (hi - lo) + lo)


def bernoulli(key: jax.Array, dtype) -> jax.Array:
    """``jax.random.bernoulli(key)`` (p = 1/2, one draw): uniform < 1/2 in the default float dtype."""
    return uniform_range(key, (), dtype) < 0.5


def uniform(key: jax.Array, shape: tuple[int, ...], dtype) -> jax.Array:
    """Uniform floats in [tiny, 1) from the mantissa bits, as ``jax.random.uniform``."""
    n = math.prod(shape)
    if jnp.dtype(dtype) == jnp.float64:
        w = threefry_bits(key, 2 * n).astype(jnp.uint64).reshape(n, 2)
        bits = (w[:, 0] << 32) | w[:, 1]
    else:
        bits = threefry_bits(key, n)
    return jnp.maximum(_unit_floats(bits, dtype), jnp.finfo(dtype).tiny).reshape(shape)


def gumbel(key: jax.Array, shape: tuple[int, ...], dtype) -> jax.Array:
    """Standard Gumbel noise, -log(-log u)."""
    return -jnp.log(-jnp.log(uniform(key, shape, dtype)))


def normal(key: jax.Array, shape: tuple[int, ...], dtype) -> jax.Array:
    """Standard normal noise by the inverse CDF, sqrt(2) erfinv(2u - 1), 2u - 1 kept inside (-1, 1)."""
    lo = jnp.nextafter(jnp.asarray(-1.0, dtype), jnp.asarray(0.0, dtype))
    x = jnp.maximum(2.0 * uniform(key, shape, dtype) - 1.0, lo)
    return jnp.sqrt(jnp.asarray(2.0, dtype)) * jax.scipy.special.erfinv(x)
