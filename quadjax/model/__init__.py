"""The paper's model: plant (eqs. 1-2), coordinates (3-6), observer (7-8), controller (9-24);
the rival observers (:mod:`~quadjax.model.observer`, :mod:`~quadjax.model.kalman`).

The model's functions take one trajectory's arrays, shaped as their annotations say, or a batch
of trajectories held in extra trailing axes of every argument: they index and stack along
leading axes only and broadcast over the rest. The closed loop integrates whole batches this
way, each model scalar a contiguous vector over the batch.

Each discrete choice (observer, controller and its switching law, reference, actuators,
aerodynamics) is a class; the one table of their scenario names is
:data:`quadjax.config.choices.CHOICES`.
"""
