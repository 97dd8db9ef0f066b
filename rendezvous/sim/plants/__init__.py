"""Plants: what the controller's (v, omega) commands drive.

Every backend implements :class:`rendezvous.sim.plants.base.Plant`; the runner
(:mod:`rendezvous.run.loop`) is the same for all of them.
"""
