"""Pictures: off-screen rendering, videos and the paper's figures.

Only what renders imports this layer; nothing below it does.

- :mod:`.render`: GL set-up, replay of a run directory, overlays, HUD.
- :mod:`.video`: MP4/GIF streaming.
- :mod:`.figures`: the paper's figures from a run directory (matplotlib).
"""
