"""Runs: the closed loop over a plant and the run directory.

- :mod:`.loop`: backends, the closed loop (:func:`simulate`) and :func:`run`.
"""
