"""Seeded generators for many runs at once, numpy's own streams bit for bit.

forkctl seeds each run's draws with ``np.random.default_rng(np.random.SeedSequence([seed,
key]))``, ``key`` naming the draws (the start perturbation's, the sensor noise's). Built
one at a time, such a generator costs about 15 µs: SeedSequence's hashing, then PCG64's
seeding from its words. A batch simulator resetting a hundred lanes a step would spend
most of its reset there. ``pcg64_words`` computes the same PCG64 states for many seeds
in one pass (SeedSequence's hash over ``uint32`` arrays, the lanes last; PCG64's two
seeding steps in 128-bit arithmetic on pairs of ``uint64`` words), and ``reseed`` puts a
kept generator in one of them: its draws are then those of a generator built afresh, to
the bit. The words themselves are a generator's state for compiled code: the batch's
compiled step draws its noise from them (``forkctl.sim.draws``).

This is written by hand, after numpy's documented algorithms (``SeedSequence``: the
entropy mixed into a pool of four words, as in M. E. O'Neill's ``seed_seq``
alternative; PCG64's ``srandom``), because numpy has no batch form of either;
``tests/test_seeding.py`` holds it to numpy's own objects on edge and random seeds.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

_MASK32, _MASK64 = 0xFFFFFFFF, (1 << 64) - 1
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875  # SeedSequence's hashmix
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED  # its generate_state
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715  # its mix
_MULTIPLIER = (  # PCG64's 128-bit LCG multiplier, its high and low words
    np.uint64(0x2360ED051FC65DA4),
    np.uint64(0x4385DF649FCCF645),
)
_LOW32 = np.uint64(_MASK32)
_1, _32, _63 = np.uint64(1), np.uint64(32), np.uint64(63)
_POOL = 4


def _hash_constants(start: int, multiplier: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``(xor, multiply)`` constants of ``count`` hash steps, ``(count, 1)`` each: a
    running constant, multiplied on after each xor (the same for every seed)."""
    xors, multiplies, value = [], [], start
    for _ in range(count):
        xors.append(value)
        value = (value * multiplier) & _MASK32
        multiplies.append(value)
    return tuple(np.array(c, dtype=np.uint32)[:, None] for c in (xors, multiplies))


_FILL = _hash_constants(_INIT_A, _MULT_A, _POOL + _POOL * (_POOL - 1))  # hashmix, in order
_GENERATE = _hash_constants(_INIT_B, _MULT_B, 2 * _POOL)  # generate_state's eight words
_SHIFT = np.uint32(16)
HASHING = (
    *(np.concatenate(part).ravel().astype(np.uint64) for part in zip(_FILL, _GENERATE)),
    np.uint64(_MIX_L),
    np.uint64(_MIX_R),
)
"""SeedSequence's hash constants for compiled code (``forkctl.sim.draws.seed_words``):
the xors, then the multipliers, of its twenty hashmix steps followed by its eight
generate_state steps, as ``uint64``; then its mix's two multipliers."""


def _hash(values: np.ndarray, xor: np.ndarray, multiply: np.ndarray) -> np.ndarray:
    values = (values ^ xor) * multiply
    return values ^ (values >> _SHIFT)


def _add128(a: tuple, b: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``a + b`` mod 2¹²⁸ on ``(high, low)`` pairs of ``uint64`` arrays."""
    low = a[1] + b[1]
    return a[0] + b[0] + (low < a[1]).astype(np.uint64), low


def _multiply128(a: tuple, b: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``a · b`` mod 2¹²⁸ on ``(high, low)`` pairs of ``uint64`` arrays: the low words'
    full product from their 32-bit halves, the cross products' low words on top."""
    a0, a1 = a[1] & _LOW32, a[1] >> _32
    b0, b1 = b[1] & _LOW32, b[1] >> _32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    middle = (p00 >> _32) + (p01 & _LOW32) + (p10 & _LOW32)
    carried = p11 + (p01 >> _32) + (p10 >> _32) + (middle >> _32)
    return carried + a[0] * b[1] + a[1] * b[0], a[1] * b[1]


def pcg64_words(
    seeds: Sequence[int] | np.ndarray, key: int | Sequence[int] | np.ndarray
) -> np.ndarray:
    """``(len(seeds), 4)`` ``uint64``: the PCG64 state of ``SeedSequence([seed, key])``
    for each seed as its words, the state's high and low, then the increment's (a
    compiled generator's state: ``forkctl.sim.draws``); ``key`` one for all or one a
    seed. Seeds and keys lie in ``[0, 2³²)``; others are refused."""
    seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
    keys = np.broadcast_to(np.asarray(key, dtype=np.int64), seeds.shape)
    for values in (seeds, keys):
        if values.size and (values.min() < 0 or values.max() > _MASK32):
            raise ValueError("pcg64_words: seeds and keys must lie in [0, 2**32)")
    # SeedSequence([seed, key]): two words of entropy; the pool's other two hash 0.
    pool = np.zeros((_POOL, seeds.size), np.uint32)
    pool[0], pool[1] = seeds, keys
    xors, multiplies = _FILL
    pool = _hash(pool, xors[:_POOL], multiplies[:_POOL])
    step = _POOL
    for source in range(_POOL):  # every word mixed into every other, in turn
        # The three targets of a source change apart from each other: mixed together.
        targets = [target for target in range(_POOL) if target != source]
        hashed = _hash(pool[source], xors[step : step + 3], multiplies[step : step + 3])
        mixed = np.uint32(_MIX_L) * pool[targets] - np.uint32(_MIX_R) * hashed
        pool[targets] = mixed ^ (mixed >> _SHIFT)
        step += 3
    # generate_state(4, uint64): eight words from the pool in turn, paired low word first.
    words = _hash(pool[np.arange(2 * _POOL) % _POOL], *_GENERATE).astype(np.uint64)
    initial_high, initial_low, sequence_high, sequence_low = words[0::2] | (words[1::2] << _32)
    # PCG64's srandom: the increment 2·sequence + 1; a step, the seed added, a step.
    inc = (sequence_high << _1) | (sequence_low >> _63), (sequence_low << _1) | _1
    state = _add128(_multiply128(_add128(inc, (initial_high, initial_low)), _MULTIPLIER), inc)
    return np.stack([*state, *inc], axis=1)


def pcg64_states(seeds: Sequence[int] | np.ndarray, key: int) -> list[tuple[int, int]]:
    """``(state, inc)`` of ``np.random.PCG64(np.random.SeedSequence([seed, key]))`` for each
    of ``seeds`` (each and ``key`` in ``[0, 2³²)``; others are refused): ``pcg64_words``
    as Python integers."""
    return [
        ((state_high << 64) | state_low, (inc_high << 64) | inc_low)
        for state_high, state_low, inc_high, inc_low in pcg64_words(seeds, key).tolist()
    ]


def generator_words(seeds: Sequence[int], key: int | Sequence[int]) -> np.ndarray:
    """``pcg64_words`` for any seeds and keys numpy's ``SeedSequence`` takes: those beyond
    ``[0, 2³²)`` read from numpy's own PCG64, built one at a time."""
    seeds = [int(seed) for seed in seeds]
    keys = [int(k) for k in np.broadcast_to(np.asarray(key, dtype=object), len(seeds))]
    inside = [k for k in range(len(seeds)) if 0 <= seeds[k] <= _MASK32 and 0 <= keys[k] <= _MASK32]
    words = np.empty((len(seeds), 4), np.uint64)
    words[inside] = pcg64_words([seeds[k] for k in inside], [keys[k] for k in inside])
    for k in sorted(set(range(len(seeds))) - set(inside)):
        state = np.random.PCG64(np.random.SeedSequence([seeds[k], keys[k]])).state["state"]
        value, inc = state["state"], state["inc"]
        words[k] = [value >> 64, value & _MASK64, inc >> 64, inc & _MASK64]
    return words


def reseed(generator: np.random.Generator, state: tuple[int, int]) -> np.random.Generator:
    """``generator`` (on PCG64) put in ``state`` (``pcg64_states``' entry): from here it draws
    what a generator built from that seed draws."""
    generator.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": state[0], "inc": state[1]},
        "has_uint32": 0,
        "uinteger": 0,
    }
    return generator


BATCHED = 16
"""From this many seeds on, their states are computed together; below, numpy builds each
generator itself (the same generator: only the cost differs)."""


def seeded_generators(
    seeds: Sequence[int], key: int, kept: Sequence[np.random.Generator | None] | None = None
) -> Iterator[np.random.Generator]:
    """``np.random.default_rng(np.random.SeedSequence([seed, key]))`` for each seed in turn,
    put into the generators of ``kept`` where given (``None``: a new one). Each is seeded
    as it is taken, so a generator kept twice serves both seeds in turn."""
    seeds = [int(seed) for seed in seeds]
    if len(seeds) < BATCHED or min(seeds) < 0 or max(seeds) > _MASK32:
        for seed in seeds:
            yield np.random.default_rng(np.random.SeedSequence([seed, key]))
        return
    kept = [None] * len(seeds) if kept is None else kept
    for generator, state in zip(kept, pcg64_states(seeds, key)):
        yield reseed(generator or np.random.Generator(np.random.PCG64(0)), state)


def standard_normals(seeds: Sequence[int], key: int, count: int) -> np.ndarray:
    """``(len(seeds), count)``: each row the first ``count`` standard normals of the seed's
    generator (``seeded_generators``), drawn on one kept generator for large batches."""
    kept = [np.random.Generator(np.random.PCG64(0))] * len(seeds)
    rows = [generator.standard_normal(count) for generator in seeded_generators(seeds, key, kept)]
    return np.array(rows).reshape(-1, count)
