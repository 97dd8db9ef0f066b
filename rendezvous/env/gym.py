"""Gymnasium registration of the single-agent environment (needs the ``rl`` extra).

Ids (registered on ``import rendezvous.env`` when Gymnasium is installed, or by
:func:`register`)::

    gymnasium.make("rendezvous/Paper-v0")       # scenario "paper"
    gymnasium.make("rendezvous/PaperTree-v0")   # scenario "paper-tree"
    gymnasium.make("rendezvous/Rendezvous-v0", scenario="swarm", random_init=True)

Keyword arguments are those of :func:`rendezvous.env.load` (``scenario``,
``action``, ``observation``, ``time_limit``, ``random_init``, ...) plus
``render_mode`` (None or ``"rgb_array"``) and ``render_size`` (height, width).
:class:`RendezvousGymEnv` is a ``gymnasium.Env`` over the dm_control environment
(no shimmy needed): the observation space is a ``Dict`` of float64 ``Box`` es with
the dm_control spec's shapes and bounds, the action space the ``Box`` of the
action spec ((N, 2), float64); a broken edge or a collision is ``terminated``, the
time limit ``truncated``; ``reset(seed=s)`` re-seeds the task (initial layout,
sensing-fault streams); ``info`` holds ``reward_terms`` and, at the end,
``termination_reason``. The episode length comes from the scenario
(``duration_s``) or ``time_limit``: the registration sets no
``max_episode_steps`` of its own.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from dm_env import specs
from gymnasium import spaces

from ..errors import UnknownNameError
from .camera import check_render_size, free_rendering, render_overview
from .checks import check_action_array, check_seed
from .dmc import load

__all__ = ["RendezvousGymEnv", "GYM_IDS", "register"]

GYM_IDS = ("rendezvous/Paper-v0", "rendezvous/PaperTree-v0", "rendezvous/Rendezvous-v0")
_DEFAULT_SCENARIO = {"rendezvous/Paper-v0": "paper", "rendezvous/PaperTree-v0": "paper-tree",
                     "rendezvous/Rendezvous-v0": "paper"}


def _space(spec) -> spaces.Box:
    if isinstance(spec, specs.BoundedArray):
        lo = np.broadcast_to(spec.minimum, spec.shape).astype(np.float64)
        hi = np.broadcast_to(spec.maximum, spec.shape).astype(np.float64)
        return spaces.Box(lo, hi, spec.shape, np.float64)
    return spaces.Box(-np.inf, np.inf, spec.shape, np.float64)


class RendezvousGymEnv(gymnasium.Env):
    """A ``gymnasium.Env`` of :func:`rendezvous.env.load` (module docstring).

    Args:
      render_mode: None or ``"rgb_array"`` (the ``overview`` camera).
      render_size: (height, width) of the frames, px.
      kwargs: keyword arguments of :func:`rendezvous.env.load`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, render_mode: str | None = None, render_size=(360, 640), **kwargs):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UnknownNameError("render_mode", render_mode, self.metadata["render_modes"])
        self.render_size = check_render_size(render_size)
        self.dm_env = load(**kwargs)
        self.task = self.dm_env.task
        self.render_mode = render_mode
        self.metadata = dict(self.metadata,
                             render_fps=round(1.0 / self.dm_env.control_timestep()))
        self.observation_space = spaces.Dict(
            {k: _space(s) for k, s in self.dm_env.observation_spec().items()})
        self.action_space = _space(self.dm_env.action_spec())

    def _obs(self, ts) -> dict:
        return {k: np.array(v, dtype=np.float64) for k, v in ts.observation.items()}

    def _info(self, reason: str | None = None) -> dict:
        info = {"reward_terms": self.task.reward_terms(self.dm_env.physics)}
        if reason is not None:
            info["termination_reason"] = reason
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            check_seed(seed)  # before Gymnasium's own check (its error is not ours)
        super().reset(seed=seed)
        if seed is not None:
            self.task.reseed(seed)
        ts = self.dm_env.reset()
        return self._obs(ts), self._info()

    def step(self, action):
        ts = self.dm_env.step(check_action_array(action, self.action_space.shape, "action"))
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = bool(ts.last() and not terminated)
        reason = self.task.termination_reason if terminated else (
            "time_limit" if truncated else None)
        return self._obs(ts), float(ts.reward), terminated, truncated, self._info(reason)

    def render(self):
        return render_overview(self.dm_env.physics, self.render_mode, self.render_size)

    def close(self):
        """Free the rendering context (made by the first render(); a later one remakes it)."""
        free_rendering(self.dm_env.physics)


def _make(env_id: str):
    def make(**kwargs):
        kwargs.setdefault("scenario", _DEFAULT_SCENARIO[env_id])
        return RendezvousGymEnv(**kwargs)

    return make


def register() -> None:
    """Register :data:`GYM_IDS` with Gymnasium (again: a no-op)."""
    for env_id in GYM_IDS:
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:make_{_slug(env_id)}",
                               disable_env_checker=False)


def _slug(env_id: str) -> str:
    return env_id.split("/")[1].split("-")[0].lower()


make_paper = _make("rendezvous/Paper-v0")
make_papertree = _make("rendezvous/PaperTree-v0")
make_rendezvous = _make("rendezvous/Rendezvous-v0")
