"""Figure helpers in the paper's styles (matplotlib / seaborn)."""

from robustvla.plots.frames import frame_strip

__all__ = ["frame_strip"]
