"""Elementwise math whose bits do not depend on the CPU: compiled ufuncs over libm.

numpy picks the loops of its transcendental ufuncs by CPU at run time: on a
machine with AVX-512, ``np.exp``, ``np.log``, ``np.arctan2``, ``np.arccos``,
``np.tanh`` and others run vectorized code (SVML and numpy's own) whose last bits
differ from the scalar C library's; on AVX2 ``np.tanh`` differs too. A recorded
command or pose computed with them would then depend on the machine. The ufuncs
here call the C library's scalar function on each element (numba, compiled
without fastmath and without a vector math library), the same call numpy makes
on CPUs without those loops, so a run on the default path gives the same bits on
every x86-64 CPU (``tests/test_portability.py``).

Each is a numpy ufunc (broadcasting, ``out=``, scalars give numpy scalars) for
float64: ``sin``, ``cos``, ``arctan2``, ``exp``, ``log``, ``log1p``, ``tanh``,
``arccos``; :func:`hypot` is ``sqrt(x^2 + y^2)`` (IEEE operations only; without
the C library's overflow guard, fine for arguments below 1e150), and :func:`sinc`
is numpy's ``sinc`` (sin(pi x) / (pi x)) over :func:`sin`.

``sqrt``, ``+ - * /``, comparisons and numpy's reductions along short axes are
correctly rounded or fixed in order on every CPU: use numpy's own for those.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["sin", "cos", "arctan2", "hypot", "exp", "log", "log1p", "tanh", "arccos", "sinc"]

_F1 = ["float64(float64)"]
_F2 = ["float64(float64, float64)"]


def _ufunc(sig):
    return numba.vectorize(sig, cache=True, nopython=True)


@_ufunc(_F1)
def sin(x):
    """sin(x), x in rad."""
    return math.sin(x)


@_ufunc(_F1)
def cos(x):
    """cos(x), x in rad."""
    return math.cos(x)


@_ufunc(_F2)
def arctan2(y, x):
    """The angle of (x, y), rad in [-pi, pi]."""
    return math.atan2(y, x)


@_ufunc(_F2)
def hypot(x, y):
    """sqrt(x^2 + y^2) by IEEE operations (no overflow guard: |x|, |y| < 1e150)."""
    return math.sqrt(x * x + y * y)


@_ufunc(_F1)
def exp(x):
    """e^x."""
    return math.exp(x)


@_ufunc(_F1)
def log(x):
    """Natural logarithm (NaN for x < 0, -inf at 0)."""
    if x < 0.0:
        return math.nan
    if x == 0.0:
        return -math.inf
    return math.log(x)


@_ufunc(_F1)
def log1p(x):
    """log(1 + x), accurate for small x (NaN for x < -1, -inf at -1)."""
    if x < -1.0:
        return math.nan
    if x == -1.0:
        return -math.inf
    return math.log1p(x)


@_ufunc(_F1)
def tanh(x):
    """Hyperbolic tangent."""
    return math.tanh(x)


@_ufunc(_F1)
def arccos(x):
    """acos(x), rad in [0, pi] (NaN outside [-1, 1])."""
    if x > 1.0 or x < -1.0:
        return math.nan
    return math.acos(x)


def sinc(x):
    """numpy's normalized ``sinc``, sin(pi x) / (pi x) (1 at 0), over :func:`sin`."""
    y = np.pi * np.where(x == 0, 1.0e-20, np.asarray(x, dtype=float))
    return sin(y) / y


if numba.config.USING_SVML:  # pragma: no cover - numba imported first, with SVML installed
    import warnings

    warnings.warn("numba uses Intel SVML in this process (it was imported before rendezvous, "
                  "which sets NUMBA_DISABLE_INTEL_SVML=1): compiled math may differ in the "
                  "last bit from other machines", RuntimeWarning, stacklevel=2)
