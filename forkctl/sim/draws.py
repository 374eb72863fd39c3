"""numpy's random streams in compiled code, for the batch's compiled step.

Each lane's generator is numpy's PCG64 (XSL-RR 128/64) kept as its state's four words
(``seeding.pcg64_words``' layout: the state's high and low words, the increment's), and
its standard normals are numpy's ziggurat in numpy's order of draws, on numba's copy of
numpy's tables. ``seed_words`` seeds generators as ``SeedSequence([seed, key])`` does.
All of it is numpy's to the bit (``tests/test_seeding.py``); written by hand because
numpy's generators cannot be called lane by lane from compiled code.
"""

from __future__ import annotations

import numpy as np

from forkctl.sim.compiled import compiled, inlined, numba

if numba is not None:
    # numpy's ziggurat tables for its standard normals, as numba's own generators take them
    # (a module numba keeps private: were it moved, this import fails, not the draws).
    from numba.np.random._constants import (
        fi_double,
        ki_double,
        wi_double,
        ziggurat_nor_inv_r,
        ziggurat_nor_r,
    )

_U64 = np.uint64
# PCG64's 128-bit multiplier, its high and low words; masks; shifts.
_MULTIPLIER_HIGH, _MULTIPLIER_LOW = _U64(0x2360ED051FC65DA4), _U64(0x4385DF649FCCF645)
_LOW32, _LOW52, _BYTE = _U64(0xFFFFFFFF), _U64(0x000FFFFFFFFFFFFF), _U64(0xFF)
_U0, _U1, _U8, _U11, _U16, _U32, _U58, _U63, _U64_BITS = (
    _U64(k) for k in (0, 1, 8, 11, 16, 32, 58, 63, 64)
)


@inlined
def _high_product(a, b):
    """The high word of the 128-bit product of the words ``a`` and ``b`` (from halves)."""
    a0, a1, b0, b1 = a & _LOW32, a >> _U32, b & _LOW32, b >> _U32
    low, cross, other = a0 * b0, a0 * b1, a1 * b0
    middle = (low >> _U32) + (cross & _LOW32) + (other & _LOW32)
    return a1 * b1 + (cross >> _U32) + (other >> _U32) + (middle >> _U32)


@inlined
def _next_word(generators, lane):
    """``PCG64.random_raw()`` of lane ``lane``'s generator: one step of the 128-bit LCG,
    then the output of the new state (its words xor-ed, rotated by its top six bits)."""
    high, low = generators[lane, 0], generators[lane, 1]
    product = low * _MULTIPLIER_LOW
    new_low = product + generators[lane, 3]
    carry = _U1 if new_low < product else _U64(0)
    new_high = (
        _high_product(low, _MULTIPLIER_LOW)
        + high * _MULTIPLIER_LOW
        + low * _MULTIPLIER_HIGH
        + generators[lane, 2]
        + carry
    )
    generators[lane, 0], generators[lane, 1] = new_high, new_low
    rotation, word = new_high >> _U58, new_high ^ new_low
    return (word >> rotation) | (word << ((_U64_BITS - rotation) & _U63))


@inlined
def _next_double(generators, lane):
    """numpy's ``next_double``: the top 53 bits of a word, scaled to [0, 1)."""
    return np.float64(_next_word(generators, lane) >> _U11) * (1.0 / 9007199254740992.0)


@compiled
def standard_normal(generators, lane):
    """``Generator.standard_normal()`` of lane ``lane``'s generator, numpy's ziggurat in
    its order of draws (``random_standard_normal`` in numpy's ``distributions.c``)."""
    while True:
        word = _next_word(generators, lane)
        layer = np.intp(word & _BYTE)
        word >>= _U8
        magnitude = (word >> _U1) & _LOW52
        x = np.float64(magnitude) * wi_double[layer]
        if word & _U1:
            x = -x
        if magnitude < ki_double[layer]:
            return x  # inside the layer's box: nearly every draw
        if layer == 0:  # the tail, beyond the base layer
            while True:
                xx = -ziggurat_nor_inv_r * np.log1p(-_next_double(generators, lane))
                yy = -np.log1p(-_next_double(generators, lane))
                if yy + yy > xx * xx:
                    tail = ziggurat_nor_r + xx
                    return -tail if (magnitude >> _U8) & _U1 else tail
        else:
            below, above = fi_double[layer], fi_double[layer - 1]
            if (above - below) * _next_double(generators, lane) + below < np.exp(-0.5 * x * x):
                return x


@inlined
def _hash_word(value, xor, multiply):
    """SeedSequence's hash of a 32-bit word (held in a ``uint64``)."""
    value = ((value ^ xor) * multiply) & _LOW32
    return value ^ (value >> _U16)


@compiled
def seed_words(seeds, keys, hashing):
    """``seeding.pcg64_words`` compiled, seed by seed: ``(len(seeds), 4)`` the PCG64
    state of ``SeedSequence([seed, key])`` as its words, for ``seeds`` and ``keys`` in
    ``[0, 2³²)``; ``hashing``: ``seeding.HASHING``. The same hash and seeding steps, in
    64-bit words masked to 32 bits where SeedSequence works in 32."""
    xors, multiplies, mix_left, mix_right = hashing
    out = np.empty((len(seeds), 4), np.uint64)
    pool, words = np.empty(4, np.uint64), np.empty(8, np.uint64)
    for lane in range(len(seeds)):
        pool[0], pool[1], pool[2], pool[3] = _U64(seeds[lane]), _U64(keys[lane]), _U0, _U0
        for i in range(4):
            pool[i] = _hash_word(pool[i], xors[i], multiplies[i])
        step = 4
        for source in range(4):  # every word mixed into every other, in turn
            for target in range(4):
                if source != target:
                    hashed = _hash_word(pool[source], xors[step], multiplies[step])
                    mixed = (mix_left * pool[target] - mix_right * hashed) & _LOW32
                    pool[target] = mixed ^ (mixed >> _U16)
                    step += 1
        for i in range(8):  # generate_state: eight words from the pool in turn
            words[i] = _hash_word(pool[i % 4], xors[step + i], multiplies[step + i])
        initial_high, initial_low = words[0] | (words[1] << _U32), words[2] | (words[3] << _U32)
        sequence_high, sequence_low = words[4] | (words[5] << _U32), words[6] | (words[7] << _U32)
        # PCG64's srandom: the increment 2·sequence + 1; a step, the seed added, a step.
        inc_high = (sequence_high << _U1) | (sequence_low >> _U63)
        inc_low = (sequence_low << _U1) | _U1
        low = inc_low + initial_low
        high = inc_high + initial_high + (_U1 if low < inc_low else _U0)
        product = low * _MULTIPLIER_LOW
        high = _high_product(low, _MULTIPLIER_LOW) + high * _MULTIPLIER_LOW + low * _MULTIPLIER_HIGH
        low = product + inc_low
        high = high + inc_high + (_U1 if low < product else _U0)
        out[lane, 0], out[lane, 1], out[lane, 2], out[lane, 3] = high, low, inc_high, inc_low
    return out


@compiled
def standard_normals(words, count):
    """``(len(words), count)``: the first ``count`` standard normals of each generator
    whose state is a row of ``words`` (``seeding.pcg64_words``), as numpy draws them."""
    generators = words.copy()
    out = np.empty((len(words), count))
    for lane in range(len(words)):
        for k in range(count):
            out[lane, k] = standard_normal(generators, lane)
    return out
