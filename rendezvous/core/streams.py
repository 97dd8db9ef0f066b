"""A run's named random sub-streams for many worlds at once, drawn in compiled code.

A run draws its sensing faults from named sub-streams of its generator
(:func:`rendezvous.scenario.perturb.substream`: ``numpy.random.default_rng(seed)``'s
seed sequence with the key ``0x5EED0000 + (crc32(name) & 0xFFFF)`` appended to its
spawn key, a PCG64 generator). Making B x S such ``Generator`` objects in Python costs
about 100 us each; here their states are derived in one compiled call
(:func:`seed_states`: numpy's ``SeedSequence`` hash and PCG64 seeding) and drawn
from in compiled code: :func:`next_double` is ``Generator.random()`` and
:func:`normal` ``Generator.normal(0, scale)`` (numpy's ziggurat, its tables), bit for
bit (``tests/test_streams.py`` draws against numpy).

A state is 4 uint64 words ``(state_hi, state_lo, inc_hi, inc_lo)`` of PCG64's 128-bit
state and increment; ``states`` arrays are (B, S, 4), one row per world and stream,
advanced in place. :func:`generator_state` reads one from a ``numpy`` PCG64 generator.
"""

from __future__ import annotations

import math
import zlib

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numba.np.random._constants import (  # numpy's ziggurat tables, as numba ships them
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)

from .kernels import njit

__all__ = ["stream_key", "seed_states", "generator_state", "next_uint64", "next_double",
           "normal", "next_double_words", "normal_words"]

_STREAM_BASE = 0x5EED0000
_M32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_ONE = np.uint64(1)
# SeedSequence's hash constants (numpy/random/bit_generator.pyx)
_INIT_A = np.uint64(0x43B0D7E5)
_MULT_A = np.uint64(0x931E8875)
_INIT_B = np.uint64(0x8B51F9DD)
_MULT_B = np.uint64(0x58F38DED)
_MIX_L = np.uint64(0xCA01F9DD)
_MIX_R = np.uint64(0x4973F715)
_XSHIFT = np.uint64(16)
# PCG64's multiplier (pcg64.h: PCG_DEFAULT_MULTIPLIER_HIGH, _LOW)
_MUL_HI = np.uint64(2549297995355413924)
_MUL_LO = np.uint64(4865540595714422341)
_TO_DOUBLE = 1.0 / 9007199254740992.0
_KI = np.ascontiguousarray(ki_double, dtype=np.uint64)
_WI = np.ascontiguousarray(wi_double, dtype=np.float64)
_FI = np.ascontiguousarray(fi_double, dtype=np.float64)
_NOR_R = float(ziggurat_nor_r)
_NOR_INV_R = float(ziggurat_nor_inv_r)


def stream_key(name: str) -> int:
    """The spawn-key word of the sub-stream ``name`` (as ``substream`` appends it)."""
    return _STREAM_BASE + (zlib.crc32(name.encode()) & 0xFFFF)


# ----------------------------------------------------------------------------- 128-bit

_MUL = (int(_MUL_HI) << 64) | int(_MUL_LO)


@intrinsic
def _lcg128(typingctx, s_hi, s_lo, i_hi, i_lo):
    """(state * multiplier + inc) mod 2**128 of PCG64's 128-bit words, as LLVM i128 (the
    CPU's 64 x 64 -> 128 multiply), returned as (hi, lo)."""
    sig = types.UniTuple(types.uint64, 2)(types.uint64, types.uint64, types.uint64,
                                         types.uint64)

    def codegen(context, builder, signature, args):
        i128 = ir.IntType(128)
        a, b, c, d = (builder.zext(x, i128) for x in args)
        sh = ir.Constant(i128, 64)
        state = builder.or_(builder.shl(a, sh), b)
        inc = builder.or_(builder.shl(c, sh), d)
        new = builder.add(builder.mul(state, ir.Constant(i128, _MUL)), inc)
        hi = builder.trunc(builder.lshr(new, sh), ir.IntType(64))
        lo = builder.trunc(new, ir.IntType(64))
        return context.make_tuple(builder, signature.return_type, (hi, lo))

    return sig, codegen


@njit(inline=True)
def _step(st):
    """PCG64's LCG step on st = (state_hi, state_lo, inc_hi, inc_lo), in place."""
    hi, lo = _lcg128(st[0], st[1], st[2], st[3])
    st[0] = hi
    st[1] = lo


@njit(inline=True)
def _output(hi, lo):
    """PCG64's XSL-RR output of the state words (hi, lo): 64 random bits."""
    x = hi ^ lo
    rot = hi >> np.uint64(58)
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))


@njit(inline=True)
def next_uint64(st):
    """The next 64 random bits of the PCG64 state ``st`` (4,) uint64 (XSL-RR), advancing it."""
    _step(st)
    return _output(st[0], st[1])


# The draws on a state's words held in locals: a loop that draws many numbers from a few
# states keeps their words in registers, with no array view per state (each costs a
# reference count) and no store and load of the state per draw. The functions on a
# state array below are these, with the words read and written back.


@njit(inline=True)
def next_double_words(hi, lo, inc_hi, inc_lo):
    """:func:`next_double` on the state words ``(hi, lo, inc_hi, inc_lo)`` held in locals:
    ``(x, hi, lo)``, the draw and the advanced words (the increment does not change;
    write ``hi, lo`` back to the state after)."""
    hi, lo = _lcg128(hi, lo, inc_hi, inc_lo)
    # < 2**53: exact as a signed integer, whose conversion the CPU does in one instruction
    return np.float64(np.int64(_output(hi, lo) >> np.uint64(11))) * _TO_DOUBLE, hi, lo


@njit(inline=True)
def _sign(r):
    """-1.0 when the low bit of ``r`` is set, else 1.0: numpy's ``if (r & 0x1) x = -x`` as a
    product (x * -1.0 is -x exactly, -0.0 for 0.0 too) without a branch, which the
    random bit would mispredict half of the time."""
    return 1.0 - 2.0 * np.float64(np.int64(r & _ONE))


@njit(inline=True)
def _try(hi, lo, inc_hi, inc_lo):
    """One try of numpy's ziggurat: (x, rabs, idx, accepted on the fast path, hi, lo)."""
    hi, lo = _lcg128(hi, lo, inc_hi, inc_lo)
    r = _output(hi, lo)
    idx = np.int64(r & np.uint64(0xFF))
    r = r >> np.uint64(8)
    rabs = (r >> _ONE) & np.uint64(0x000FFFFFFFFFFFFF)
    x = (np.float64(np.int64(rabs)) * _WI[idx]) * _sign(r)  # rabs < 2**52: exact
    return x, rabs, idx, rabs < _KI[idx], hi, lo


@njit
def _normal_slow(hi, lo, inc_hi, inc_lo, x, rabs, idx):
    """numpy's ziggurat after a try missed the fast path (about 1 % of draws): (x, hi, lo).
    A call of its own, out of the fast path's loop (inlined, it slows every draw)."""
    while True:
        if idx == 0:
            while True:
                u, hi, lo = next_double_words(hi, lo, inc_hi, inc_lo)
                xx = -_NOR_INV_R * math.log1p(-u)
                u, hi, lo = next_double_words(hi, lo, inc_hi, inc_lo)
                yy = -math.log1p(-u)
                if yy + yy > xx * xx:
                    if ((rabs >> np.uint64(8)) & _ONE) == _ONE:
                        return -(_NOR_R + xx), hi, lo
                    return _NOR_R + xx, hi, lo
        else:
            u, hi, lo = next_double_words(hi, lo, inc_hi, inc_lo)
            if (_FI[idx - 1] - _FI[idx]) * u + _FI[idx] < math.exp(-0.5 * x * x):
                return x, hi, lo
        x, rabs, idx, fast, hi, lo = _try(hi, lo, inc_hi, inc_lo)
        if fast:
            return x, hi, lo


@njit(inline=True)
def normal_words(hi, lo, inc_hi, inc_lo, scale):
    """:func:`normal` on the state words held in locals (as :func:`next_double_words`):
    ``(x, hi, lo)``."""
    x, rabs, idx, fast, hi, lo = _try(hi, lo, inc_hi, inc_lo)
    if not fast:
        x, hi, lo = _normal_slow(hi, lo, inc_hi, inc_lo, x, rabs, idx)
    return 0.0 + scale * x, hi, lo


@njit(inline=True)
def next_double(st):
    """``Generator.random()``: a float64 in [0, 1) from the state ``st`` (4,), advancing it."""
    x, st[0], st[1] = next_double_words(st[0], st[1], st[2], st[3])
    return x


@njit(inline=True)
def normal(st, scale):
    """``Generator.normal(0.0, scale)`` from the state ``st`` (4,), advancing it."""
    x, st[0], st[1] = normal_words(st[0], st[1], st[2], st[3], scale)
    return x


# ----------------------------------------------------------------------------- seeding


@njit
def _hashmix(value, hc):
    value = (value ^ hc[0]) & _M32
    hc[0] = (hc[0] * _MULT_A) & _M32
    value = (value * hc[0]) & _M32
    return value ^ (value >> _XSHIFT)


@njit
def _mix(x, y):
    r = ((_MIX_L * x) - (_MIX_R * y)) & _M32
    return r ^ (r >> _XSHIFT)


@njit
def _seed_one(entropy, n_ent, key, out):
    """PCG64(SeedSequence(entropy, spawn_key=(key,)))'s state into out (4,)."""
    words = np.zeros(5, dtype=np.uint64)  # the run entropy padded to the pool, then the key
    for i in range(n_ent):
        words[i] = entropy[i]
    words[4] = key
    pool = np.zeros(4, dtype=np.uint64)
    hc = np.empty(1, dtype=np.uint64)
    hc[0] = _INIT_A
    for i in range(4):
        pool[i] = _hashmix(words[i], hc)
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                pool[i_dst] = _mix(pool[i_dst], _hashmix(pool[i_src], hc))
    for i_dst in range(4):
        pool[i_dst] = _mix(pool[i_dst], _hashmix(words[4], hc))
    # generate_state(4, uint64): 8 uint32 words from the pool, cycled
    h = _INIT_B
    w32 = np.empty(8, dtype=np.uint64)
    for i in range(8):
        v = (pool[i % 4] ^ h) & _M32
        h = (h * _MULT_B) & _M32
        v = (v * h) & _M32
        w32[i] = v ^ (v >> _XSHIFT)
    seed_hi = w32[0] | (w32[1] << _S32)
    seed_lo = w32[2] | (w32[3] << _S32)
    inc_hi = w32[4] | (w32[5] << _S32)
    inc_lo = w32[6] | (w32[7] << _S32)
    # pcg_setseq_128_srandom_r: state = 0, inc = initseq << 1 | 1, step, state += initstate, step
    out[0] = np.uint64(0)
    out[1] = np.uint64(0)
    out[2] = (inc_hi << _ONE) | (inc_lo >> np.uint64(63))
    out[3] = (inc_lo << _ONE) | _ONE
    _step(out)
    lo = out[1] + seed_lo
    carry = _ONE if lo < out[1] else np.uint64(0)
    out[0] = out[0] + seed_hi + carry
    out[1] = lo
    _step(out)


@njit
def _seed_all(entropy, n_ent, keys, out):
    for b in range(entropy.shape[0]):
        for s in range(keys.shape[0]):
            _seed_one(entropy[b], n_ent[b], keys[s], out[b, s])


def seed_states(seeds, names) -> np.ndarray:
    """(B, S, 4) uint64: the states of ``substream(default_rng(seeds[b]), names[s])``.

    Args:
      seeds: (B,) integers in [0, 2**64) (a run's scenario seed).
      names: S sub-stream names (``"sensing.position"``, ...).

    Raises:
      ValueError: a seed out of range.
    """
    seeds = [int(s) for s in seeds]
    if any(not 0 <= s < 2**64 for s in seeds):
        raise ValueError("seeds must be integers in [0, 2**64)")
    ent = np.zeros((len(seeds), 2), dtype=np.uint64)
    n_ent = np.ones(len(seeds), dtype=np.int64)
    for b, s in enumerate(seeds):
        ent[b, 0] = s & 0xFFFFFFFF
        ent[b, 1] = s >> 32
        n_ent[b] = 2 if s >> 32 else 1
    keys = np.array([stream_key(n) for n in names], dtype=np.uint64)
    out = np.zeros((len(seeds), len(keys), 4), dtype=np.uint64)
    _seed_all(ent, n_ent, keys, out)
    return out


def generator_state(rng: np.random.Generator) -> np.ndarray:
    """(4,) uint64: the current state of a PCG64 ``numpy`` generator (it is not advanced).

    Raises:
      ValueError: ``rng`` is not a PCG64 generator.
    """
    st = rng.bit_generator.state
    if st.get("bit_generator") != "PCG64":
        raise ValueError(f"needs a PCG64 generator, got {st.get('bit_generator')!r}")
    s, inc = int(st["state"]["state"]), int(st["state"]["inc"])
    m = (1 << 64) - 1
    return np.array([s >> 64, s & m, inc >> 64, inc & m], dtype=np.uint64)
