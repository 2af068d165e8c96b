"""User estimators that break the contract (tests of the one-line errors, loaded as module:Class)."""

import numpy as np


class _Broken:
    def reset(self, perception) -> None:
        self.n_cups = perception.n_cups

    def step(self, frame) -> np.ndarray:
        raise NotImplementedError


class WrongLength(_Broken):
    def step(self, frame):
        return np.full(self.n_cups + 1, 1 / (self.n_cups + 1))


class ReturnsNaN(_Broken):
    def step(self, frame):
        return np.full(self.n_cups, np.nan)


class Negative(_Broken):
    def step(self, frame):
        p = np.zeros(self.n_cups)
        p[0] = -0.5
        return p


class SumsToThree(_Broken):
    def step(self, frame):
        return np.full(self.n_cups, 3.0 / self.n_cups)


class NeedsArguments(_Broken):
    def __init__(self, weights):
        self.weights = weights


class NoStep:
    def reset(self, perception) -> None:
        pass
