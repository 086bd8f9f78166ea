"""Small sampling primitives driven by pre-drawn uniforms (one PRNG call per step, sliced).

Each helper takes ``u`` in [0, 1) and is exact for the distribution it names; drawing all
uniforms of a step in one ``jax.random.uniform`` call keeps the step's random-number cost low.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def sample_target(target: jnp.ndarray, key) -> jnp.ndarray:
    """int32[...]: a uniform draw from the support of each row of ``target`` (f32[..., A], a rule
    set's choice as a distribution, e.g. ``policies.alert_triage_target``). The one helper here
    that draws its uniforms itself, from ``key``: a reference policy's whole step."""
    idx, _ = choose_uniform(target > 0, jax.random.uniform(key, target.shape[:-1]))
    return idx.astype(jnp.int32)


def choose_uniform(mask: jnp.ndarray, u: jnp.ndarray):
    """Uniformly chosen index among the True entries of ``mask`` (last axis), given ``u`` in [0, 1).

    Picks the ``floor(u * count)``-th True entry. The mask is packed into 32-bit words and the
    entry is found with population counts (a 5-step binary search inside the word), which is far
    cheaper on CPU than a cumulative sum over the axis. Returns ``(index, any)``; ``index`` is 0
    when ``mask`` has no True entry.
    """
    words = pack_bits(mask)
    per_word = lax.population_count(words).astype(jnp.int32)
    count = per_word.sum(-1)
    k = jnp.minimum((u * count).astype(jnp.int32), jnp.maximum(count - 1, 0))
    upto = jnp.cumsum(per_word, axis=-1)
    word = jnp.argmax(upto > k[..., None], axis=-1)
    k = k - jnp.take_along_axis(upto - per_word, word[..., None], axis=-1)[..., 0]
    w = jnp.take_along_axis(words, word[..., None], axis=-1)[..., 0]
    pos = jnp.zeros_like(k)
    for width in (16, 8, 4, 2, 1):  # binary search for the k-th set bit of w
        low = lax.population_count(w & jnp.uint32((1 << width) - 1)).astype(jnp.int32)
        up = k >= low
        k = jnp.where(up, k - low, k)
        w = jnp.where(up, w >> width, w)
        pos = pos + jnp.where(up, width, 0)
    return jnp.where(count > 0, word * 32 + pos, 0).astype(jnp.int32), count > 0


def choose_weighted(weights: jnp.ndarray, u: jnp.ndarray) -> jnp.ndarray:
    """Index drawn with probability proportional to non-negative ``weights`` (last axis)."""
    cdf = jnp.cumsum(weights, axis=-1)
    total = cdf[..., -1:]
    return jnp.argmax(cdf > u[..., None] * total, axis=-1).astype(jnp.int32)


def bernoulli(u: jnp.ndarray, p) -> jnp.ndarray:
    return u < p


def uniforms16(key, n: int) -> jnp.ndarray:
    """``n`` independent uniforms on [0, 1) with 16-bit resolution, from ``ceil(n/2)`` random words.

    Two uniforms per 32-bit word halve the PRNG cost, which dominates a CPU step otherwise. The
    resolution (1/65536) biases probabilities such as 0.01 by less than 0.1 % of their value.
    """
    import jax

    bits = jax.random.bits(key, ((n + 1) // 2,), jnp.uint32)
    halves = jnp.concatenate([bits & 0xFFFF, bits >> 16])[:n]
    return halves.astype(jnp.float32) * (1.0 / 65536.0)


def pack_bits(mask: jnp.ndarray) -> jnp.ndarray:
    """Pack a bool array's last axis into uint32 words (bit i of word j = entry 32 j + i)."""
    n = mask.shape[-1]
    n_words = (n + 31) // 32
    padded = jnp.pad(mask, [(0, 0)] * (mask.ndim - 1) + [(0, n_words * 32 - n)])
    bits = padded.reshape(mask.shape[:-1] + (n_words, 32)).astype(jnp.uint32)
    return (bits << jnp.arange(32, dtype=jnp.uint32)).sum(-1).astype(jnp.uint32)


def lowest_set_bit(w: jnp.ndarray):
    """Index of the lowest set bit of uint32 ``w`` and whether one exists (index 32 if none)."""
    w = w.astype(jnp.uint32)
    return lax.population_count((w & (~w + jnp.uint32(1))) - jnp.uint32(1)).astype(jnp.int32), w != 0


def first_set_index(words: jnp.ndarray):
    """First True entry of a packed mask ``[..., W]`` (index, any); index 0 if none."""
    nonzero = words != 0
    word = jnp.argmax(nonzero, axis=-1)
    w = jnp.take_along_axis(words, word[..., None], axis=-1)[..., 0]
    bit, _ = lowest_set_bit(w)
    found = nonzero.any(-1)
    return jnp.where(found, word * 32 + bit, 0).astype(jnp.int32), found
