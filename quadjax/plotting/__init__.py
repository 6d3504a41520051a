"""Figures drawn from result datasets."""

from .trajectories import plot_paper_figures, plot_trajectory_summary

__all__ = ["plot_paper_figures", "plot_trajectory_summary"]
