"""The lab: many runs at once.

- :mod:`.sweep`: resumable parameter sweeps (``rendezvous sweep``); specs in ``sweeps/``.
- :mod:`.compare`: policies over the same episodes (``rendezvous compare``).
- :mod:`.backends`: one scenario on both backends (``rendezvous compare-backends``).
- :mod:`.executor` runs their jobs (``--engine process`` or ``batch``:
  :mod:`.batch`, the jobs as batches of worlds).
"""
