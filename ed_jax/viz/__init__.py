"""Depth colour maps and multi-panel figures (PNG, matplotlib Agg, no display needed).

Public API: :func:`colorize_depth`, :func:`colorize_relative_error`, :func:`save_panels`,
:class:`DepthPanel`, and the paper's embodied-depth figures :func:`save_nine_panel` (Fig. 2)
and :func:`save_error_distribution` (Fig. 3).
"""

from ed_jax.viz.colormaps import colorize, colorize_depth, colorize_relative_error
from ed_jax.viz.embodied_figures import save_error_distribution, save_nine_panel
from ed_jax.viz.panels import DepthPanel, save_panels

__all__ = [
    "DepthPanel",
    "colorize",
    "colorize_depth",
    "colorize_relative_error",
    "save_error_distribution",
    "save_nine_panel",
    "save_panels",
]
