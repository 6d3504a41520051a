"""Gain tuning: an optax optimiser through the solve, raced against CMA-ES on the same kernel.

:mod:`.config` reads tuning files, :mod:`.gains` maps an unconstrained vector to admissible
gains, :mod:`.objective` builds the cost and its gradient, :mod:`.optimize` runs the methods
with checkpoints and held-out evaluation, and :mod:`.report` writes the outputs.
"""
