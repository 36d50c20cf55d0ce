"""Policies by name: `create(name, **config)`, `load_artifact(path)`, `known_policies()`.

Each policy module registers its class with `@register("name")`. A built-in
policy's module is imported when that policy is first asked for, not before:
the names come from the table below, so a process that only needs the names or
the hard-coded controller never imports torch (four of the five need it).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from services.policy.artifact import ArtifactError, read_artifact
from services.policy.base import LearnedPolicy, Policy, check_policy_class
from telesocial.config import ConfigError, from_dict
from telesocial.errors import TelesocialError

P = TypeVar("P", bound=type[Policy])

#: The built-in policies and the module that registers each, imported on first use.
BUILTINS: dict[str, str] = {
    "hardcoded": "services.policy.hardcoded",
    "dbsoc": "services.policy.dbsoc",
    "lstm": "services.policy.lstm",
    "conv": "services.policy.conv",
    "gbr": "services.policy.gbr",
}

_REGISTRY: dict[str, type[Policy]] = {}

__all__ = [
    "ArtifactError",
    "UnknownPolicyError",
    "create",
    "known_policies",
    "load_artifact",
    "policy_class",
    "register",
]


class UnknownPolicyError(TelesocialError, ValueError):
    """A policy name nobody registered; the message lists the known ones."""

    def __init__(self, name: str, known: list[str]) -> None:
        self.policy = name
        self.known = known
        super().__init__(f"unknown policy {name!r} (known: {', '.join(known)})")


def register(name: str) -> Callable[[P], P]:
    """Class decorator: register a Policy under `name` (checked now, not at first use)."""

    def decorate(cls: P) -> P:
        check_policy_class(cls)
        existing = _REGISTRY.get(name)
        if existing is not None and existing is not cls:
            raise ValueError(f"policy {name!r} is already registered ({existing.__qualname__})")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return decorate


def _registered(name: str) -> type[Policy] | None:
    """The class registered as `name`, importing its built-in module if need be."""
    if name not in _REGISTRY and name in BUILTINS:
        importlib.import_module(BUILTINS[name])
        if name not in _REGISTRY:
            raise RuntimeError(f"{BUILTINS[name]} did not register policy {name!r}")
    return _REGISTRY.get(name)


def known_policies() -> list[str]:
    """Every policy name, built-in or registered, sorted; imports no policy module."""
    return sorted(set(BUILTINS) | set(_REGISTRY))


def policy_class(name: str) -> type[Policy]:
    cls = _registered(name)
    if cls is None:
        raise UnknownPolicyError(name, known_policies())
    return cls


def create(name: str, **config: Any) -> Policy:
    """A new policy of `name` with config fields overridden by `config` (nested dicts for
    nested configs). Learned policies come untrained (random weights, seeded); ConfigError
    names a bad key or value."""
    cls = policy_class(name)
    return cls(from_dict(cls.Config, config))


def load_artifact(path: str | Path) -> Policy:
    """The policy saved in artifact directory `path`, from those files alone.

    A policy without weights (the hard-coded controller) loads from a config-only
    artifact (services/policy/config_artifact.py): its manifest's config, and a weights
    file that holds no arrays (hashed like any other, so a tuned config cannot change
    unseen). ArtifactError for a missing directory or file, a content-hash mismatch
    (changed or truncated files), a bad manifest, an unknown policy, a config that does
    not fit the policy, weights that do not fit the manifest's config, or weights given
    to a policy that has none.
    """
    manifest, arrays = read_artifact(path)
    name = manifest["policy"]
    cls = _registered(name)
    if cls is None:
        raise ArtifactError(f"{path}: policy {name!r} is not known (known: {known_policies()})")
    learned = issubclass(cls, LearnedPolicy)
    if not learned and arrays:
        shown = ", ".join(sorted(arrays)[:3]) + (", …" if len(arrays) > 3 else "")
        raise ArtifactError(
            f"{path}: policy {name!r} takes no weights (a config-only artifact), "
            f"yet the artifact holds {len(arrays)} arrays ({shown})"
        )
    try:
        config = from_dict(cls.Config, manifest["config"])
    except ConfigError as exc:
        raise ArtifactError(f"{path}: manifest config does not fit {name}: {exc}") from None
    policy = cls(config)
    if isinstance(policy, LearnedPolicy):
        _restore(policy, path, manifest, arrays)
    policy.artifact = manifest["content_hash"]
    policy.artifact_path = str(path)
    task = manifest.get("task", "")
    policy.task = task if isinstance(task, str) else ""
    policy.reset()
    return policy


def _restore(
    policy: LearnedPolicy, path: str | Path, manifest: dict[str, Any], arrays: dict[str, Any]
) -> None:
    """Weights and normalisation into `policy`; ArtifactError where they do not fit."""
    normalisation = manifest.get("normalisation", {})
    if not isinstance(normalisation, dict):
        raise ArtifactError(f"{path}: manifest normalisation is not an object")
    try:
        policy.restore(arrays, normalisation)
    except ArtifactError as exc:
        raise ArtifactError(f"{path}: {exc}") from None
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise ArtifactError(f"{path}: weights do not fit the manifest: {exc}") from None
