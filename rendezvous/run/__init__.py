"""Runs: the closed loop over a plant and the run directory.

- :mod:`.loop`: backends, the closed loop (:func:`simulate`) and :func:`run`.
- :mod:`.batch`: many worlds in lockstep (:func:`~.batch.simulate_batch`,
  :func:`~.batch.run_batch`), each its single run bit for bit.
"""
