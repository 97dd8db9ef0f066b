"""The checks every environment applies to what a caller hands it (numpy only).

Actions, seeds and sizes are refused with the package's error family
(:class:`~rendezvous.errors.ScenarioError`, naming the argument as the caller wrote it
and what it may be) rather than converted: a complex action is not cut to its real
part, a seed of 1.5 is not taken as 1, an action of strings does not reach numpy's
own ``ValueError``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..errors import ScenarioError, real_number

__all__ = ["MAX_SEED", "check_action_array", "check_seed", "check_seeds", "check_max_neighbours",
           "check_real"]

MAX_SEED = 2**32 - 1
"""The largest seed (numpy's RandomState takes [0, 2**32 - 1])."""


def check_action_array(value, shape: tuple[int, ...], field: str = "action") -> np.ndarray:
    """``value`` as a float64 array of ``shape``: real numbers (integers, floats or booleans;
    never complex, strings or objects), finite. A float64 array is returned as it is (not
    copied): the callers only read it.

    Raises:
      ScenarioError: naming ``field``, the shape or dtype wanted and what was given.
    """
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as e:  # ragged nested lists
        raise ScenarioError(field, f"must be an array of numbers of shape {shape}, got "
                                   f"{type(value).__name__} ({str(e).splitlines()[0][:80]})"
                            ) from None
    if a.dtype.kind not in "biuf":
        raise ScenarioError(field, f"must hold real numbers (float64), got dtype {a.dtype}")
    if a.shape != tuple(shape):
        raise ScenarioError(field, f"must have shape {tuple(shape)}, got {a.shape}")
    a = a.astype(np.float64, copy=False)
    # one pass without a temporary for the common case: a sum is finite only when every
    # term is (NaN and +-inf propagate); a finite sum that overflowed is checked in full
    with np.errstate(over="ignore", invalid="ignore"):
        total = float(np.add.reduce(a, axis=None))
    if not math.isfinite(total) and not np.isfinite(a).all():
        where = [int(i) for i in np.argwhere(~np.isfinite(a))[0]]
        if a.ndim == 1:
            what = f"got {a.tolist()}"
        elif a.ndim == 2:
            what = f"robot {where[0]} has {a[where[0]].tolist()}"
        else:
            what = f"world {where[0]}, robot {where[1]} has {a[where[0], where[1]].tolist()}"
        raise ScenarioError(field, f"must be finite; {what}")
    return a


def check_seed(value, field: str = "seed") -> int:
    """An integer seed in [0, :data:`MAX_SEED`] (a Python or numpy integer, not a bool
    and not a float: 1.5 is refused, not taken as 1).

    Raises:
      ScenarioError: naming ``field`` and the range.
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not (
            0 <= int(value) <= MAX_SEED):
        raise ScenarioError(field, f"must be an integer in [0, 2**32 - 1], got {value!r}")
    return int(value)


def check_seeds(seed, num_envs: int, default: int) -> list[int]:
    """One seed per world: None -> default + b; an int s -> s + b; a sequence as given;
    every one checked by :func:`check_seed`."""
    if seed is None:
        return [check_seed(int(default) + b, "seed") for b in range(num_envs)]
    if isinstance(seed, Sequence | np.ndarray) and not isinstance(seed, str):
        seeds = [check_seed(s, f"seed[{b}]") for b, s in enumerate(seed)]
        if len(seeds) != num_envs:
            raise ScenarioError("seed", f"needs one seed per world ({num_envs}), got {len(seeds)}")
        return seeds
    first = check_seed(seed)
    if first + num_envs - 1 > MAX_SEED:
        raise ScenarioError("seed", f"world b is seeded with seed + b: at most "
                                    f"2**32 - {num_envs} for {num_envs} worlds, got {seed!r}")
    return [first + b for b in range(num_envs)]


def check_max_neighbours(value, n: int) -> int:
    """K, the neighbour slots of a local observation: ``value`` in [1, max(1, N - 1)] (a
    robot senses at most the N - 1 others), or N - 1 (at least 1) if None.

    Raises:
      ScenarioError: ``value`` is not an integer in that range.
    """
    most = max(1, n - 1)
    if value is None:
        return most
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not (
            1 <= value <= most):
        raise ScenarioError("max_neighbours", f"must be an integer in [1, {most}] (a robot "
                                              f"senses at most the N - 1 = {n - 1} others), "
                                              f"got {value!r}")
    return int(value)


def check_real(value, field: str) -> float:
    """A real number (not a bool, a string or None), as a float.

    Raises:
      ScenarioError: naming ``field``.
    """
    return real_number(field, value)
