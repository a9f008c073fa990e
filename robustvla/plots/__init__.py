"""Figure helpers in the paper's styles (matplotlib / seaborn)."""

from robustvla.plots.frames import frame_strip
from robustvla.plots.mixed import mixed_figure
from robustvla.plots.sweeps import noise_sweep_figure
from robustvla.plots.table1 import table1_figure

__all__ = ["frame_strip", "mixed_figure", "noise_sweep_figure", "table1_figure"]
