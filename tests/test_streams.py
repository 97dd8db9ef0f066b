"""A run's named sub-streams derived and drawn in compiled code (rendezvous.core.streams)
against numpy's SeedSequence, PCG64 and Generator, draw for draw."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from rendezvous.core.streams import (
    generator_state,
    next_double,
    next_double_words,
    normal,
    normal_words,
    seed_states,
)
from rendezvous.scenario.perturb import substream


@njit
def _draw(st, n, scale, out_normal, out_uniform):
    for i in range(n):
        out_normal[i] = normal(st, scale)
    for i in range(n):
        out_uniform[i] = next_double(st)


@njit
def _draw_words(st, n, scale, out_normal, out_uniform):
    """As :func:`_draw`, with the state's words in locals (written back at the end)."""
    hi, lo = st[0], st[1]
    for i in range(n):
        out_normal[i], hi, lo = normal_words(hi, lo, st[2], st[3], scale)
    for i in range(n):
        out_uniform[i], hi, lo = next_double_words(hi, lo, st[2], st[3])
    st[0], st[1] = hi, lo


def test_seed_states_are_the_run_substreams():
    seeds = [0, 1, 7, 12345, 2**31 - 1, 2**32 + 5, 2**63 + 11]
    names = ["sensing.position", "sensing.dropout", "sensing.heading", "policy.random"]
    states = seed_states(seeds, names)
    assert states.shape == (len(seeds), len(names), 4) and states.dtype == np.uint64
    for b, seed in enumerate(seeds):
        for s, name in enumerate(names):
            ref = substream(np.random.default_rng(seed), name)
            np.testing.assert_array_equal(states[b, s], generator_state(ref))
    assert len({tuple(x) for x in states.reshape(-1, 4)}) == states.shape[0] * states.shape[1]
    with pytest.raises(ValueError, match="seeds"):
        seed_states([-1], names)


@pytest.mark.parametrize("draw", [_draw, _draw_words], ids=["state", "words"])
@pytest.mark.parametrize("seed,name", [(3, "sensing.position"), (2**40 + 1, "sensing.dropout")])
def test_draws_are_numpys(seed, name, draw):
    """200,000 normals (the ziggurat's tail and wedges included, both signs) and uniforms,
    then the state: numpy's, bit for bit, drawn from the state array or from its words in
    locals."""
    n, scale = 200_000, 0.37
    st = seed_states([seed], [name])[0, 0].copy()
    got_n, got_u = np.empty(n), np.empty(n)
    draw(st, n, scale, got_n, got_u)
    ref = substream(np.random.default_rng(seed), name)
    want_n = ref.normal(0.0, scale, n)
    np.testing.assert_array_equal(got_n, want_n)
    np.testing.assert_array_equal(got_u, ref.random(n))
    np.testing.assert_array_equal(st, generator_state(ref))
    assert np.abs(want_n).max() > 3.6541528853610088 * scale  # the tail was drawn
    assert (np.signbit(got_n) == (want_n < 0)).all() and 0.45 < (want_n < 0).mean() < 0.55


def test_generator_state_refuses_other_bit_generators():
    with pytest.raises(ValueError, match="PCG64"):
        generator_state(np.random.Generator(np.random.MT19937(0)))
