"""The data behind the paper's figures, computed from the library (:mod:`robustvla.plots` draws them).

- :mod:`~robustvla.figures.perturbation_examples`: Fig. 2, the 17 perturbations on LIBERO.
"""
