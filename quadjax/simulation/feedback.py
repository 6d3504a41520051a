"""What the controller acts on: the observer's estimate (the paper) or the true state."""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx

from ..model.observer import AbstractObserver
from ..model.plant import attitude_of, measured_output


class AbstractFeedback(eqx.Module):
    """What the controller acts on; ``controller.feedback`` names one
    (:data:`quadjax.config.choices.CHOICES`)."""

    uses_estimate: eqx.AbstractClassVar[bool]  # whether the observer's domain matters

    @abc.abstractmethod
    def controller_input(self, state, observer: AbstractObserver):
        """The state the controller acts on, with the sines and cosines of its attitude
        (``state``: a :class:`~quadjax.simulation.spec.ClosedLoopState`)."""

    @abc.abstractmethod
    def tracked_output(self, state, y):
        """The outputs (x, y, z, psi) whose error an integral surface integrates."""


class OutputFeedback(AbstractFeedback):
    """The paper's output feedback: the controller acts on the observer's estimate."""

    uses_estimate: ClassVar[bool] = True

    def controller_input(self, state, observer):
        return observer.estimate(state.observer)

    def tracked_output(self, state, y):
        return y


class StateFeedback(AbstractFeedback):
    """The controller acts on the true state (a reference for the separation principle)."""

    uses_estimate: ClassVar[bool] = False

    def controller_input(self, state, observer):
        return state.X, attitude_of(state.X)

    def tracked_output(self, state, y):
        return measured_output(state.X)
