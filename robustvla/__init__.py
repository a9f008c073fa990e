"""robustvla: evaluate and train Vision-Language-Action policies under multi-modal perturbations.

A reproduction of "RobustVLA: On Robustness of VLA Models against Multi-Modal Perturbations".
Sub-packages: ``perturbations`` (the 17 uncertainties), ``envs`` (LIBERO as gymnasium envs),
``track`` (MLflow and Rerun), ``profiles`` (smoke / cpu / paper sizes).
"""

from robustvla.render_backend import set_render_backend

set_render_backend()  # before any submodule imports mujoco or robosuite: they fix their GL context at import

__version__ = "0.1.0"
