"""The policy contract: `reset()`, `act(tracks) -> (v, ω)`, state inside the object.

Everything registered (`registry.register`) is a `Policy`; the learned ones are
`LearnedPolicy`, which adds fitting and the arrays an artifact stores. The
contract is checked when a class is registered, so anything in the registry can
be hot-swapped by the policy service.

`predict(messages)` is the offline form of `act`: the outputs of one whole
sequence from a fresh `reset()`, computed in batch where the model allows it.
It must equal calling `act` message by message (tested to 1e-5), which is what
makes offline metrics (Table I) statements about the policy that actually runs.
Both clip to the base's velocity envelope (`RobotLimits`): the demonstrations
lie inside it, so clipping never raises the error, and a command the base could
not execute is never produced.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from schemas.messages import Tracks
from services.policy.train_config import Log
from telesocial.robot import RobotLimits

if TYPE_CHECKING:
    from services.policy.dataset import Episode
    from services.policy.train_config import TrainConfig

LIMITS = RobotLimits()


def clip_command(v: float, omega: float, limits: RobotLimits = LIMITS) -> tuple[float, float]:
    """(v, ω) inside the base's envelope, as Python floats."""
    v = min(max(float(v), limits.v_min), limits.v_max)
    omega = min(max(float(omega), -limits.omega_max), limits.omega_max)
    return v, omega


def clip_commands(out: np.ndarray, limits: RobotLimits = LIMITS) -> np.ndarray:
    """(T, 2) commands inside the envelope, float64 (so that act and predict agree)."""
    out = np.asarray(out, dtype=np.float64).copy()
    np.clip(out[:, 0], limits.v_min, limits.v_max, out=out[:, 0])
    np.clip(out[:, 1], -limits.omega_max, limits.omega_max, out=out[:, 1])
    return out


class Policy(ABC):
    """What drives the robot: one `act` per `perception/tracks` message."""

    #: The registered name; set by `registry.register`.
    name: ClassVar[str] = ""
    #: The config dataclass `create(name, **config)` builds.
    Config: ClassVar[type]
    learned: ClassVar[bool] = False

    def __init__(self, config: Any = None) -> None:
        self.config = config if config is not None else self.Config()
        if not isinstance(self.config, self.Config):
            raise TypeError(f"{self.name}: config must be a {self.Config.__name__}")
        #: Content hash of the artifact this policy was loaded from ("" if none).
        self.artifact = ""
        #: The task of the artifact's demonstrations ("" if none).
        self.task = ""
        #: The artifact directory it was loaded from ("" if none), as given.
        self.artifact_path = ""

    @abstractmethod
    def reset(self) -> None:
        """Forget all history: the next `act` is the first of an episode."""

    @abstractmethod
    def act(self, tracks: Tracks) -> tuple[float, float]:
        """(v, ω) for one message, updating the history held inside."""

    def predict(self, messages: Sequence[Tracks]) -> np.ndarray:
        """(T, 2) float64 outputs of one sequence from a fresh reset. This reference form
        resets before and after; the subclasses compute it in batch and leave the state
        that `act` carries alone (so a live policy can be evaluated offline)."""
        self.reset()
        out = np.array([self.act(m) for m in messages], dtype=np.float64).reshape(-1, 2)
        self.reset()
        return out

    def config_dict(self) -> dict[str, Any]:
        from telesocial.config import to_dict

        return to_dict(self.config)


class LearnedPolicy(Policy):
    """A policy with weights: fitted on demonstrations, saved as an artifact."""

    learned: ClassVar[bool] = True
    #: Whether `fit` with `TrainConfig.warm_start` goes on from the current weights
    #: (False: it fits anew whatever the setting, as GBR's fresh trees do).
    warm_starts: ClassVar[bool] = True

    @abstractmethod
    def fit(
        self,
        train: Sequence[Episode],
        val: Sequence[Episode],
        settings: TrainConfig,
        log: Log,
    ) -> dict[str, Any]:
        """Fit on `train`, stop early on `val`; returns what the manifest records."""

    @abstractmethod
    def export(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(weights as named numeric arrays, input normalisation as JSON data)."""

    @abstractmethod
    def restore(self, arrays: dict[str, np.ndarray], normalisation: dict[str, Any]) -> None:
        """Take weights and normalisation back; ArtifactError where they do not fit the
        config this policy was built with."""


def check_policy_class(cls: type) -> None:
    """What `registry.register` checks: a concrete Policy with a config dataclass."""
    import inspect

    if not (isinstance(cls, type) and issubclass(cls, Policy)):
        raise TypeError(f"{cls!r} is not a Policy subclass")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(getattr(cls, "__abstractmethods__", ())))
        raise TypeError(f"{cls.__name__} does not implement {missing}")
    config = getattr(cls, "Config", None)
    if not (isinstance(config, type) and dataclasses.is_dataclass(config)):
        raise TypeError(f"{cls.__name__}.Config must be a dataclass")
