"""Large teams: seeded random initial configurations with a connected tree.

A swarm is grown one robot at a time: each new robot picks a random
existing robot as its parent and is placed at a random bearing and a distance in
[spacing_min_m, spacing_max_m] (< R) from it, rejecting places that overlap any
robot already placed. A parent whose tries failed ``_FULL_AFTER`` times is no
longer drawn (deep inside a large team almost every place is taken; small teams
rarely reach that count, and draw exactly as if every robot stayed a candidate).
Overlaps are found with a spatial hash of cells one clearance wide: only the
robots in the 3 x 3 cells around a candidate are compared (the same decisions
as a scan of every robot). The result has a directed spanning tree rooted at
robot 0 (the informed robot) whose every edge is shorter than R, so Assumption 1
holds in both topologies.

Teams of up to :data:`COMPILED_FROM` - 1 robots grow in Python (:func:`grow_python`,
the reference); larger ones in compiled code (:func:`grow_compiled`, numba, drawing
from the same ``Generator``: numba's ``integers`` and ``uniform`` are numpy's, draw for
draw, on the generator's own state). The two place every robot at the same bits and
leave the generator in the same state (``tests/test_swarm.py``): 100,000 robots take
0.65 s compiled, 19 s in Python.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..core.kernels import njit
from ..errors import ScenarioError, real_number

__all__ = ["generate_swarm", "grow_python", "grow_compiled", "COMPILED_FROM"]

_FULL_AFTER = 16
"""A robot stops being drawn as a parent after this many places around it were taken."""
_MAX_TRIES_PER_ROBOT = 10_000
"""The generator gives up (ScenarioError) after this many draws per robot on average; a
free place is found in a few draws (a robot at the rim of the team has room all round)."""
COMPILED_FROM = 10_000
"""Teams of this many robots or more grow in compiled code. Below it, Python grows them in
at most 0.6 s (10,000 robots), less than the compile of the first use (about 4 s, once per
installation)."""


def generate_swarm(
    *,
    n: int,
    rng: np.random.Generator,
    sensing_radius_m: float,
    body_radius_m: float,
    spacing_min_m: float,
    spacing_max_m: float,
    center_xy=(0.0, 0.0),
):
    """A random connected team.

    Args:
      n: number of robots, >= 1.
      rng: the generator (seeded by the caller).
      sensing_radius_m: R, m; every tree edge is shorter than R.
      body_radius_m: robots keep at least 2 body radii + 1 cm apart, m.
      spacing_min_m, spacing_max_m: range of parent-child distances, m.
      center_xy: where the team's centroid is moved to, m.

    Returns:
      (poses (N, 3) x, y, theta; parents (N,) int, -1 for the root robot 0).
    """
    if n < 1:
        raise ScenarioError("swarm.n", f"must be >= 1, got {n}")
    if not (math.isfinite(real_number("robot.body_radius_m", body_radius_m))
            and body_radius_m > 0.0):
        raise ScenarioError("robot.body_radius_m", f"must be a finite number > 0, got "
                                                   f"{body_radius_m!r}")
    clear = 2.0 * body_radius_m + 0.01
    if not clear <= spacing_min_m <= spacing_max_m < sensing_radius_m:
        raise ScenarioError(
            "swarm.spacing_min_m",
            f"need 2 body radii + 1 cm = {clear:g} <= spacing_min_m <= spacing_max_m < R = "
            f"{sensing_radius_m:g}; got {spacing_min_m:g} and {spacing_max_m:g}",
        )
    grow = grow_compiled if n >= COMPILED_FROM else grow_python
    pos, parents, placed, tries = grow(n, rng, clear, float(spacing_min_m), float(spacing_max_m))
    if placed < n:  # a bound, never reached by a valid spacing (module docstring)
        raise ScenarioError(
            "swarm", f"placed {placed} of {n} robots in {tries:,} tries "
                     f"({_MAX_TRIES_PER_ROBOT} per robot): the spacing leaves no room; "
                     "widen swarm.spacing_max_m or shrink robot.body_radius_m")
    pos += np.asarray(center_xy, dtype=float) - pos.mean(axis=0)
    theta = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([pos, theta]), parents


def grow_python(n: int, rng: np.random.Generator, clear: float, spacing_min_m: float,
                spacing_max_m: float):
    """Grow ``n`` robots around robot 0 at the origin (module docstring), in Python.

    Args:
      n: robots, >= 1. rng: the generator, advanced. clear: the least distance between
        two robots' centres, m. spacing_min_m, spacing_max_m: a child's distance to its
        parent, m.

    Returns:
      (pos (n, 2) m, parents (n,) int (-1 for robot 0), robots placed, tries made): fewer
      than ``n`` placed after ``_MAX_TRIES_PER_ROBOT * n`` tries (no room), else ``n``.
    """
    pos = np.zeros((n, 2))
    parents = np.full(n, -1, dtype=np.int64)
    clear2 = clear * clear
    cells: dict[tuple[int, int], list[int]] = {(0, 0): [0]}
    xs, ys = [0.0], [0.0]  # pos as Python floats, for the neighbour test

    def key(x: float, y: float) -> tuple[int, int]:
        return math.floor(x / clear), math.floor(y / clear)

    def free(cx: float, cy: float) -> bool:
        kx, ky = key(cx, cy)
        for ix in (kx - 1, kx, kx + 1):
            for iy in (ky - 1, ky, ky + 1):
                for j in cells.get((ix, iy), ()):
                    dx, dy = xs[j] - cx, ys[j] - cy
                    if dx * dx + dy * dy < clear2:
                        return False
        return True

    open_ids = [0]  # robots that may still take a child
    fails = [0] * n
    placed = 1
    most = _MAX_TRIES_PER_ROBOT * n
    tries = 0
    while placed < n:
        if tries == most:
            break
        tries += 1
        j = int(rng.integers(len(open_ids)))
        par = open_ids[j]
        ang = rng.uniform(-np.pi, np.pi)
        dist = rng.uniform(spacing_min_m, spacing_max_m)
        # pos[par] + dist * (cos, sin), in Python floats (libm: the same bits on any CPU)
        cx = xs[par] + dist * math.cos(ang)
        cy = ys[par] + dist * math.sin(ang)
        if free(cx, cy):
            pos[placed] = (cx, cy)
            parents[placed] = par
            cells.setdefault(key(cx, cy), []).append(placed)
            xs.append(cx)
            ys.append(cy)
            open_ids.append(placed)
            placed += 1
            continue
        fails[par] += 1
        if fails[par] >= _FULL_AFTER and len(open_ids) > 1:  # surrounded: no more draws
            open_ids[j] = open_ids[-1]
            open_ids.pop()
    return pos, parents, placed, tries


_CELL_SHIFT = 1 << 32  # a cell (kx, ky) as kx * 2**32 + ky: |ky| < 2**31 (|y| < 4e8 clear)


@njit(inline=True)
def _last_in(head, cell):
    """The last robot placed in ``cell``, or -1 (none yet)."""
    return head[cell] if cell in head else -1


@njit(inline=True)
def _free(pos, head, below, cx, cy, kx, ky, clear2):
    """Whether no placed robot of the 3 x 3 cells around cell (kx, ky) is closer to
    (cx, cy) than the clearance (its square ``clear2``)."""
    for ix in range(kx - 1, kx + 2):
        for iy in range(ky - 1, ky + 2):
            k = _last_in(head, ix * _CELL_SHIFT + iy)
            while k >= 0:
                dx = pos[k, 0] - cx
                dy = pos[k, 1] - cy
                if dx * dx + dy * dy < clear2:
                    return False
                k = below[k]
    return True


@njit
def grow_compiled(n, rng, clear, spacing_min_m, spacing_max_m):
    """:func:`grow_python` in compiled code: the same arguments, draws and results.

    The cells hold their robots as linked lists (``head``: a cell's last robot,
    ``below[i]``: the robot placed in i's cell before i, -1 at the end); the test of a
    place compares the same robots (in another order: the answer is the same)."""
    pos = np.zeros((n, 2))
    parents = np.full(n, -1, dtype=np.int64)
    clear2 = clear * clear
    head = numba.typed.Dict.empty(key_type=numba.types.int64, value_type=numba.types.int64)
    head[0] = 0  # robot 0 at the origin: cell (0, 0)
    below = np.full(n, -1, dtype=np.int64)
    open_ids = np.empty(n, dtype=np.int64)
    open_ids[0] = 0
    n_open = 1
    fails = np.zeros(n, dtype=np.int64)
    placed = 1
    most = _MAX_TRIES_PER_ROBOT * n
    tries = 0
    while placed < n:
        if tries == most:
            break
        tries += 1
        j = rng.integers(0, n_open)
        par = open_ids[j]
        ang = rng.uniform(-np.pi, np.pi)
        dist = rng.uniform(spacing_min_m, spacing_max_m)
        cx = pos[par, 0] + dist * math.cos(ang)
        cy = pos[par, 1] + dist * math.sin(ang)
        kx = math.floor(cx / clear)
        ky = math.floor(cy / clear)
        if _free(pos, head, below, cx, cy, kx, ky, clear2):
            pos[placed, 0] = cx
            pos[placed, 1] = cy
            parents[placed] = par
            cell = kx * _CELL_SHIFT + ky
            below[placed] = _last_in(head, cell)
            head[cell] = placed
            open_ids[n_open] = placed
            n_open += 1
            placed += 1
            continue
        fails[par] += 1
        if fails[par] >= _FULL_AFTER and n_open > 1:  # surrounded: no more draws
            open_ids[j] = open_ids[n_open - 1]
            n_open -= 1
    return pos, parents, placed, tries
