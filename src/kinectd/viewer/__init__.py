"""The 3-D viewer of recordings and of the live pipeline (``kinectd view``): what to draw
(:mod:`kinectd.viewer.scene`, numpy only) and the rerun logger
(:mod:`kinectd.viewer.rerun_log`, the optional ``viewer`` extra)."""
