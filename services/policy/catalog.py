"""What the policy service can run: `NAME[@ARTIFACT]` specs, the model directory, loading.

A spec names a registered policy and, for a learned one, an artifact. A policy
without weights may name one too: a config-only artifact, which holds a tuned config
(`hardcoded@models/hardcoded-tuned-follow`); its bare name is its defaults. ARTIFACT
is, in the order tried: a directory path (absolute, or relative to the working
directory), a directory under the model directory, or a content-hash prefix (at
least 6 hex digits) of exactly one artifact found there. A learned policy named
without an artifact takes the newest (manifest `created`) artifact of that
policy in the model directory, of the service's task where there is one (so that
`use lstm` on the group task does not pick up a newer follow model). Every failure
is a `LoadError` whose message says what was asked, where it looked and what it
found, so a query reply can carry it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.policy.artifact import MANIFEST, ArtifactError, read_manifest
from services.policy.base import Policy
from services.policy.registry import (
    UnknownPolicyError,
    create,
    known_policies,
    load_artifact,
    policy_class,
)
from telesocial.errors import TelesocialError

#: How deep under the model directory artifacts are looked for (models/task/name/).
SCAN_DEPTH = 3
MIN_HASH_PREFIX = 6


class LoadError(TelesocialError):
    """A spec that cannot be run: unknown policy, missing/corrupt/mismatched artifact."""


@dataclass(frozen=True)
class Spec:
    name: str
    artifact: str | None = None

    def __str__(self) -> str:
        return self.name if self.artifact is None else f"{self.name}@{self.artifact}"


def parse_spec(text: object) -> Spec:
    """`NAME` or `NAME@ARTIFACT`; LoadError for anything else."""
    if not isinstance(text, str) or not text.strip():
        raise LoadError(f"policy spec must be a non-empty string NAME[@ARTIFACT], got {text!r}")
    name, sep, artifact = text.strip().partition("@")
    if not name:
        raise LoadError(f"policy spec {text!r} has no policy name before '@'")
    if sep and not artifact:
        raise LoadError(f"policy spec {text!r} has an empty artifact after '@'")
    return Spec(name, artifact or None)


@dataclass(frozen=True)
class ArtifactInfo:
    path: Path
    policy: str
    task: str
    content_hash: str
    created: str

    def as_dict(self, model_dir: Path) -> dict[str, Any]:
        try:
            shown = str(self.path.relative_to(model_dir))
        except ValueError:
            shown = str(self.path)
        return {
            "artifact": shown,
            "policy": self.policy,
            "task": self.task,
            "content_hash": self.content_hash,
            "created": self.created,
        }


def scan_artifacts(model_dir: str | Path) -> tuple[list[ArtifactInfo], list[str]]:
    """(artifacts whose manifest reads, one line per directory whose manifest does not).

    Manifests only: weights are verified when loaded, so listing stays cheap.
    """
    root = Path(model_dir)
    found: list[ArtifactInfo] = []
    broken: list[str] = []
    if not root.is_dir():
        return found, broken
    for manifest in sorted(root.rglob(MANIFEST)):
        directory = manifest.parent
        if len(directory.relative_to(root).parts) > SCAN_DEPTH:
            continue
        try:
            data = read_manifest(directory)
        except ArtifactError as exc:
            broken.append(str(exc))
            continue
        task = data.get("task", "")
        created = data.get("created", "")
        found.append(
            ArtifactInfo(
                directory,
                data["policy"],
                task if isinstance(task, str) else "",
                data["content_hash"],
                created if isinstance(created, str) else "",
            )
        )
    return found, broken


def _artifact_hint(name: str, model_dir: str | Path) -> str:
    """A hint for a spec that names an artifact directory instead of a policy."""
    for candidate in (Path(name), Path(model_dir) / name):
        if (candidate / MANIFEST).is_file():
            try:
                policy = read_manifest(candidate)["policy"]
            except ArtifactError:
                policy = "NAME"
            return f"; {name!r} is an artifact directory: give NAME@DIR, e.g. {policy}@{name}"
    if "/" in name:
        return "; to run an artifact give NAME@DIR, e.g. lstm@models/lstm-group"
    return ""


def resolve_artifact(spec: Spec, model_dir: str | Path, task: str = "") -> Path | None:
    """The artifact directory `spec` means (None for a policy without weights named
    bare: its defaults); a bare learned name prefers artifacts of `task`."""
    try:
        cls = policy_class(spec.name)
    except UnknownPolicyError as exc:
        raise LoadError(f"{exc}{_artifact_hint(spec.name, model_dir)}") from None
    root = Path(model_dir)
    if spec.artifact is None and not cls.learned:
        # Its defaults, never the newest tuned config: bare `hardcoded` stays the paper's.
        return None
    if spec.artifact is None:
        mine = [a for a in scan_artifacts(root)[0] if a.policy == spec.name]
        if not mine:
            raise LoadError(
                f"no {spec.name} artifact in {root}/ (train one, or give {spec.name}@PATH)"
            )
        mine = [a for a in mine if a.task == task] or mine
        return max(mine, key=lambda a: (a.created, str(a.path))).path
    for candidate in (Path(spec.artifact), root / spec.artifact):
        if candidate.is_dir():
            return candidate
    prefix = spec.artifact.lower()
    if len(prefix) >= MIN_HASH_PREFIX and all(c in "0123456789abcdef" for c in prefix):
        matches = [a for a in scan_artifacts(root)[0] if a.content_hash.startswith(prefix)]
        if len(matches) == 1:
            return matches[0].path
        if len(matches) > 1:
            raise LoadError(f"artifact hash prefix {prefix!r} is ambiguous in {root}/")
    raise LoadError(
        f"no artifact {spec.artifact!r}: not a directory, not under {root}/, "
        f"not a content-hash prefix of an artifact there"
    )


def load_policy(spec: Spec, model_dir: str | Path, task: str = "") -> Policy:
    """A fresh (reset) policy for `spec`; LoadError says why not."""
    path = resolve_artifact(spec, model_dir, task)
    if path is None:
        return create(spec.name)
    try:
        policy = load_artifact(path)
    except ArtifactError as exc:
        raise LoadError(f"artifact {path}: {exc}") from None
    if policy.name != spec.name:
        raise LoadError(
            f"artifact {path} holds a {policy.name!r} policy, not {spec.name!r} (mismatched)"
        )
    return policy


def catalog(model_dir: str | Path) -> dict[str, Any]:
    """What `policy list` answers: registered names and the artifacts of the model dir."""
    root = Path(model_dir)
    artifacts, broken = scan_artifacts(root)
    return {
        "policies": [
            {"name": name, "learned": policy_class(name).learned} for name in known_policies()
        ],
        "model_dir": str(root),
        "artifacts": [a.as_dict(root) for a in artifacts],
        "unreadable": broken,
    }


def identify(spec: Spec, model_dir: str | Path, task: str = "") -> str:
    """What `spec` resolves to, `name` or `name@content_hash`, from the manifest alone:
    how the service recognises a policy it still holds warm. LoadError as `load_policy`."""
    path = resolve_artifact(spec, model_dir, task)
    if path is None:
        return spec.name
    try:
        manifest = read_manifest(path)
    except ArtifactError as exc:
        raise LoadError(f"artifact {path}: {exc}") from None
    if manifest["policy"] != spec.name:
        raise LoadError(
            f"artifact {path} holds a {manifest['policy']!r} policy, not {spec.name!r} (mismatched)"
        )
    return f"{spec.name}@{manifest['content_hash']}"
