"""Uniform point patterns on [0, 1)^d: ``random``, ``jitter`` and nested scrambled ``sobol``.

``curve`` is not a point set of its own: it is a different warp of Sobol' points onto the tree's
density (an inverse CDF along a Hilbert curve, ``ProbabilityTree.sample`` and ``core.curve``).
Asked for its uniforms here (``points``, ``rows``: what regions, plane slices and slabs warp
themselves), it gives the same seed's Sobol' points.

Every pattern is a pure function of (n, d, seed) built on integer arithmetic of our own
(SplitMix64), not on numpy's ``Generator``, whose streams may change between numpy releases:
a seed gives the same points on every machine and every numpy line.
"""
from __future__ import annotations

import functools
import os

import numpy as np

from ._sobol_table import POLY, VINIT
from .errors import PTreeError

PATTERNS = ("random", "jitter", "sobol", "curve")

#: Largest float64 below 1: pbrt's ``OneMinusEpsilon``. Every pattern returns values <= this.
ONE_MINUS_EPSILON = float(np.nextafter(1.0, 0.0))

_MASK64 = (1 << 64) - 1
_SOBOL_COLUMNS = 32          # at most 2**32 points
_SOBOL_BITS = 52             # output digits: u = integer * 2**-52 < 1
SOBOL_MAX_POINTS = 1 << _SOBOL_COLUMNS
SOBOL_MAX_DIM = len(POLY)


def _splitmix64(x: int) -> int:
    """One SplitMix64 output for the 64-bit state ``x`` (Python ints: exact on every platform)."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


def _splitmix64_array(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser over a uint64 array (numpy wraps uint64 arithmetic modulo 2**64)."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x ^= x >> np.uint64(30)
    x *= np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(27)
    x *= np.uint64(0x94D049BB133111EB)
    x ^= x >> np.uint64(31)
    return x


def resolve_seed(seed) -> int:
    """A 64-bit integer seed; ``None`` draws one from the operating system."""
    if seed is None:
        return int.from_bytes(os.urandom(8), "little")
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise PTreeError(f"seed must be an integer or None, got {seed!r}")
    return int(seed) & _MASK64


def _stream_key(seed: int, stream: int) -> int:
    return _splitmix64(_splitmix64(seed) ^ (stream * 0xD1B54A32D192ED03 & _MASK64))


def uniform_bits(n: int, seed: int, stream: int, offset: int = 0) -> np.ndarray:
    """``n`` uniform float64 in [0, 1) with 53 random bits: counter-based, so rows are nested."""
    key = np.uint64(_stream_key(seed, stream))
    counter = np.arange(offset, offset + n, dtype=np.uint64)
    # Two rounds: the first decorrelates neighbouring counters, the second the key.
    bits = _splitmix64_array(_splitmix64_array(counter ^ key))
    return (bits >> np.uint64(11)).astype(np.float64) * 2.0**-53


def _check_n_d(n, d) -> tuple[int, int]:
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)):
        raise PTreeError(f"n must be an integer, got {n!r}")
    if n < 0:
        raise PTreeError(f"n must be >= 0, got {n}")
    if isinstance(d, (bool, np.bool_)) or not isinstance(d, (int, np.integer)) or d < 1:
        raise PTreeError(f"dimension must be an integer >= 1, got {d!r}")
    return int(n), int(d)


def random_points(n: int, d: int, seed=None) -> np.ndarray:
    """Independent uniform points, (n, d). Nested: the first rows do not depend on ``n``."""
    return np.ascontiguousarray(random_rows(n, d, seed).T)


def jitter_points(n: int, d: int, seed=None) -> np.ndarray:
    """Jittered strata for any ``n``: n boxes of volume exactly 1/n, one uniform point in each.

    The unit cube is bisected recursively along the longest side of each box, the cut placed at
    the fraction floor(c/2)/c so a box holding c strata splits into boxes holding floor(c/2) and
    ceil(c/2) strata of equal volume. Aspect ratios stay bounded (at most 2:1 after each round),
    so unlike an s^d grid it needs no perfect power and leaves no stratum empty. Not nested.
    """
    n, d = _check_n_d(n, d)
    seed = resolve_seed(seed)
    lo = np.zeros((1, d))
    hi = np.ones((1, d))
    count = np.array([n], dtype=np.int64)
    done_lo, done_hi = [], []
    while count.size:
        single = count == 1
        done_lo.append(lo[single])
        done_hi.append(hi[single])
        keep = count > 1
        lo, hi, count = lo[keep], hi[keep], count[keep]
        if not count.size:
            break
        axis = np.argmax(hi - lo, axis=1)
        rows = np.arange(count.size)
        c0 = count // 2
        cut = lo[rows, axis] + (hi[rows, axis] - lo[rows, axis]) * (c0 / count)
        lo1 = lo.copy()
        hi0 = hi.copy()
        hi0[rows, axis] = cut
        lo1[rows, axis] = cut
        lo = np.concatenate([lo, lo1])
        hi = np.concatenate([hi0, hi])
        count = np.concatenate([c0, count - c0])
    lo = np.concatenate(done_lo) if done_lo else np.zeros((0, d))
    hi = np.concatenate(done_hi) if done_hi else np.zeros((0, d))
    r = np.empty((lo.shape[0], d))
    for j in range(d):
        r[:, j] = uniform_bits(lo.shape[0], seed, stream=1000 + j)
    pts = lo + (hi - lo) * r
    return np.minimum(pts, np.nextafter(hi, lo))  # half-open strata


def _sobol_direction_integers(d: int) -> list[list[int]]:
    """Unscrambled direction integers v[dim][j], 32-bit (Bratley & Fox; as scipy builds them)."""
    bits = _SOBOL_COLUMNS
    table = []
    for dim in range(d):
        if dim == 0:
            table.append([1 << (bits - 1 - j) for j in range(bits)])
            continue
        p = POLY[dim]
        m = p.bit_length() - 1
        v = list(VINIT[dim][:m]) + [0] * (bits - m)
        for j in range(m, bits):
            newv = v[j - m]
            pow2 = 1
            for k in range(m):
                pow2 <<= 1
                if (p >> (m - 1 - k)) & 1:
                    newv ^= pow2 * v[j - k - 1]
            v[j] = newv
        table.append([v[j] << (bits - 1 - j) for j in range(bits)])
    return table


def _parity(x: int) -> int:
    return bin(x).count("1") & 1


def sobol_direction_numbers(d: int, seed: int | None, scramble: bool = True):
    """The scrambled generating matrices of ``_sobol_matrices``, memoised: building them is a
    Python loop of a few thousand parity steps (2-5 ms), paid once per (d, seed) instead of per
    scatter. Read-only arrays, so a caller cannot spoil the cache."""
    return _sobol_matrices(int(d), None if seed is None else int(seed), bool(scramble))


@functools.lru_cache(maxsize=64)
def _sobol_matrices(d: int, seed: int | None, scramble: bool):
    """(d, 32) uint64 generating-matrix columns with 52 output digits, optionally scrambled.

    The scramble is Matousek's random linear matrix scramble (a random lower-triangular binary
    matrix with unit diagonal, applied to every column) plus a random digital shift, the
    randomisation scipy.stats.qmc.Sobol uses. Owen (2003) showed it has the same variance as
    Owen's nested uniform scramble; applied to the matrices it costs nothing per point, and since
    the points keep their order the sequence stays nested (a prefix of a longer run).
    Returns the columns and the per-dimension shifts as a tuple.
    """
    if d > SOBOL_MAX_DIM:
        raise PTreeError(f"sobol supports at most {SOBOL_MAX_DIM} dimensions, got {d}; "
                         "use pattern='jitter' or 'random' for more")
    base = _sobol_direction_integers(d)
    B = _SOBOL_BITS
    shift_up = B - _SOBOL_COLUMNS
    cols = np.zeros((d, _SOBOL_COLUMNS), dtype=np.uint64)
    shifts = np.zeros(d, dtype=np.uint64)
    for dim in range(d):
        colv = [c << shift_up for c in base[dim]]
        if scramble:
            key = _stream_key(seed, 5000 + dim)
            # Row i (output digit i, counted from the most significant) of the lower-triangular
            # matrix: random digits above the diagonal's position, the diagonal itself set.
            rows = []
            for i in range(B):
                r = _splitmix64(key ^ (i * 0x9E3779B97F4A7C15 & _MASK64))
                above = r >> (64 - i) if i else 0          # i random digits for the i higher ones
                row = (above << (B - i)) | (1 << (B - 1 - i))
                rows.append(row)
            new = []
            for c in colv:
                out = 0
                for i, row in enumerate(rows):
                    out |= _parity(c & row) << (B - 1 - i)
                new.append(out)
            colv = new
            shifts[dim] = _splitmix64(key ^ 0xA5A5A5A5A5A5A5A5) >> (64 - B)
        cols[dim] = colv
    cols.flags.writeable = False
    shifts.flags.writeable = False
    return cols, shifts


def sobol_points(n: int, d: int, seed=None, scramble: bool = True, skip: int = 0) -> np.ndarray:
    """The points ``skip .. skip+n-1`` of a scrambled Sobol' sequence in Gray-code order, (n, d).

    Nested: for a fixed seed, ``sobol_points(n)`` is the first n rows of ``sobol_points(m)``
    for every m > n, so adding glyphs keeps the old ones (the paper's section 9 limitation).
    Every power-of-two prefix is a (t, m, d)-net, as in natural order.
    """
    return np.ascontiguousarray(sobol_rows(n, d, seed, scramble, skip).T)


def sobol_rows(n: int, d: int, seed=None, scramble: bool = True, skip: int = 0) -> np.ndarray:
    """``sobol_points`` as (d, n): one contiguous row per dimension (what a descent reads)."""
    n, d = _check_n_d(n, d)
    if skip < 0 or skip + n > SOBOL_MAX_POINTS:
        raise PTreeError(f"sobol gives at most 2**32 points, asked for {skip + n}")
    seed = resolve_seed(seed) if scramble else 0
    cols, shifts = _direction_numbers(d, seed, scramble)
    out = np.empty((d, n))
    if n == 0:
        return out
    scale = 2.0 ** -_SOBOL_BITS
    seq = np.empty(n, dtype=np.uint64)
    if skip == 0:
        # gray(2^p + r) = gray(2^p - 1 - r) ^ 2^p: each next power-of-two block of points is the
        # block before it reversed, XORed with one column (one pass over the points in all)
        for j in range(d):
            seq[0] = shifts[j]
            size = 1
            while size < n:
                end = min(2 * size, n)
                np.bitwise_xor(seq[2 * size - end:size][::-1], cols[j, size.bit_length() - 1],
                               out=seq[size:end])
                size *= 2
            np.multiply(seq, scale, out=out[j], casting="unsafe")   # exact: seq < 2**52
        return out
    # Point i in Gray-code order is the XOR of the columns of the set bits of gray(i). Start from
    # the first point directly, then XOR-accumulate the one column that changes at each step
    # (the lowest set bit of i): one pass per dimension instead of 32.
    first = skip ^ (skip >> 1)
    low_bit = _trailing_zeros(np.arange(skip + 1, skip + n, dtype=np.int64))
    for j in range(d):
        start = np.uint64(shifts[j])
        for b in range(_SOBOL_COLUMNS):
            if (first >> b) & 1:
                start ^= cols[j, b]
        seq[0] = start
        np.take(cols[j], low_bit, out=seq[1:])
        np.bitwise_xor.accumulate(seq, out=seq)
        np.multiply(seq, scale, out=out[j], casting="unsafe")
    return out


def _trailing_zeros(i: np.ndarray) -> np.ndarray:
    """Trailing zero bits of positive int64 ``i`` (< 2**53): the exponent of the lowest set
    bit, read from its float64 representation."""
    low = (i & -i).astype(np.float64)
    return (low.view(np.int64) >> 52) - 1023


@functools.lru_cache(maxsize=64)
def _direction_numbers(d: int, seed: int, scramble: bool):
    """``sobol_direction_numbers``, kept for the seeds used last (they cost ~1 ms a dimension
    in Python), read-only."""
    cols, shifts = sobol_direction_numbers(d, seed, scramble)
    cols.setflags(write=False)
    shifts.setflags(write=False)
    return cols, shifts


def random_rows(n: int, d: int, seed=None) -> np.ndarray:
    """``random_points`` as (d, n)."""
    n, d = _check_n_d(n, d)
    seed = resolve_seed(seed)
    out = np.empty((d, n))
    for j in range(d):
        out[j] = uniform_bits(n, seed, stream=j)
    return out


def rows(pattern: str, n: int, d: int, seed=None) -> np.ndarray:
    """``points`` as (d, n): one contiguous row per dimension."""
    if pattern == "random":
        return random_rows(n, d, seed)
    if pattern in ("sobol", "curve"):       # curve: its uniforms are Sobol' (see below)
        return sobol_rows(n, d, seed)
    if pattern == "jitter":
        return np.ascontiguousarray(jitter_points(n, d, seed).T)
    raise PTreeError(f"unknown pattern {pattern!r}: it must be one of {PATTERNS}")


def points(pattern: str, n: int, d: int, seed=None) -> np.ndarray:
    """Dispatch on the pattern name; raises PTreeError for an unknown one."""
    if pattern == "random":
        return random_points(n, d, seed)
    if pattern == "jitter":
        return jitter_points(n, d, seed)
    if pattern in ("sobol", "curve"):
        return sobol_points(n, d, seed)
    raise PTreeError(f"unknown pattern {pattern!r}: it must be one of {PATTERNS}")
