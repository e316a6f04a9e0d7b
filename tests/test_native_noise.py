"""The native SMPPI's noise generator (fmu_src/toast_controller/tc_noise.c): xoshiro256** seeded
through splitmix64, Box-Muller with its own log and sin / cos polynomials. Protects: the AVX-512
and scalar loops give the same bits (the noise, hence every native run, is the same on every
machine and kernel); the polynomials give what libm's log, cos and sin give for the same uniforms
(a reference generator written here from the algorithms' definitions); the result is standard
normal (Kolmogorov-Smirnov against scipy)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from toast_controller.native import normals_f32

MASK = (1 << 64) - 1


def _splitmix64(state: int) -> tuple[int, int]:
    state = (state + 0x9E3779B97F4A7C15) & MASK
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return state, z ^ (z >> 31)


def _rotl(x: int, k: int) -> int:
    return ((x << k) | (x >> (64 - k))) & MASK


def _uniforms(seed: int, pairs: int) -> tuple[np.ndarray, np.ndarray]:
    """xoshiro256** (seeded through splitmix64) as the C generator draws Box-Muller's pairs:
    u1 = (x >> 11) + 1 over 2^53 in (0, 1], u2 = (x >> 11) over 2^53 in [0, 1)."""
    s = []
    state = seed
    for _ in range(4):
        state, z = _splitmix64(state)
        s.append(z)

    def nxt() -> int:
        result = (_rotl((s[1] * 5) & MASK, 7) * 9) & MASK
        t = (s[1] << 17) & MASK
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = _rotl(s[3], 45)
        return result

    u1, u2 = np.empty(pairs), np.empty(pairs)
    for i in range(pairs):
        u1[i] = ((nxt() >> 11) + 1) * 2.0 ** -53
        u2[i] = (nxt() >> 11) * 2.0 ** -53
    return u1, u2


@pytest.mark.parametrize("n", [1, 2, 7, 128, 129, 255, 1000])
def test_wide_and_scalar_loops_give_the_same_bits(n: int) -> None:
    """Row lengths around the batch (64 pairs) and the eight lanes, odd and even."""
    for seed in (0, 1, 0xDEADBEEF):
        assert np.array_equal(normals_f32(seed, n, wide=True), normals_f32(seed, n, wide=False)), (seed, n)
    big = 300_001
    assert np.array_equal(normals_f32(5, big, wide=True), normals_f32(5, big, wide=False))


def test_normals_equal_libm_box_muller_on_the_same_uniforms() -> None:
    """The pairs (r cos, r sin), r = sqrt(-2 ln u1), angle 2 pi u2, computed with numpy's (libm's)
    float64 log, cos and sin and rounded to float32: the same floats but for ties at most one
    float32 ulp apart (the polynomials' error is below 1e-12 before that rounding)."""
    pairs = 20_000
    u1, u2 = _uniforms(11, pairs)
    r = np.sqrt(-2.0 * np.log(u1))
    ref = np.empty(2 * pairs, np.float32)
    ref[0::2] = (r * np.cos(2.0 * np.pi * u2)).astype(np.float32)
    ref[1::2] = (r * np.sin(2.0 * np.pi * u2)).astype(np.float32)
    got = normals_f32(11, 2 * pairs)
    ulp = np.spacing(np.abs(ref))
    assert np.all(np.abs(got.astype(np.float64) - ref) <= ulp)
    assert np.mean(got == ref) > 0.999
    odd = normals_f32(11, 2 * pairs - 1)  # an odd count drops the last sine
    assert np.array_equal(odd, got[:-1])


def test_normals_are_standard_normal() -> None:
    z = normals_f32(3, 1_000_000).astype(np.float64)
    assert abs(z.mean()) < 5e-3 and abs(z.std() - 1.0) < 5e-3
    assert scipy.stats.kstest(z, "norm").pvalue > 1e-3
    assert np.abs(z).max() < 8.6  # sqrt(-2 ln 2^-53): the largest radius the uniforms allow
