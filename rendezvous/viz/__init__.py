"""Pictures: off-screen rendering, videos and the paper's figures.

Only what renders imports this layer; nothing below it does.

- :mod:`.render`: the rendering facade (GL set-up, replay of a run directory,
  overlays, HUD); it re-exports the public names of the modules below.
- :mod:`.gl`: GL set-up (sets MUJOCO_GL before mujoco is imported).
- :mod:`.style`: :class:`~.style.Style` and the overlay colours.
- :mod:`.plan`: the frame plan (which recorded sample each frame shows).
- :mod:`.replay`: replay of a run directory (:class:`~.replay.RunReplay`).
- :mod:`.geometry`: overlay geoms written into the MuJoCo scene.
- :mod:`.hud`: the HUD (Pillow) and :class:`~.hud.Panels`.
- :mod:`.priority`: background priority of helper threads and the encoder.
- :mod:`.renderer`: :class:`~.renderer.SceneRenderer` (cameras, overlays, frames).
- :mod:`.video`: MP4/GIF streaming.
- :mod:`.figures`: the paper's figures from a run directory (matplotlib).
"""
