"""Config-only artifacts: a policy without weights (the hard-coded controller) saved with
a chosen config, so that `hardcoded@DIR` runs it wherever a spec runs (`trial`, the
policy service's `policy use`, `policy list`).

The format is a trained artifact's (artifact.py), so that one reader and one
content-hash check serve both: manifest.json holds the policy, its task, its config
and how it was made (command line, source revision, creation time, package
versions, as `telesocial train` records them), and weights.npz holds no arrays. The
empty file is kept and hashed with the manifest: an edited config no longer matches
its hash. `registry.load_artifact` reads it back.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

from services.policy.artifact import write_artifact
from services.policy.base import LearnedPolicy, Policy

#: Keys the writer fills in; `extra` may not replace them.
_OWN = ("policy", "task", "config", "created", "command", "source_revision", "versions")


def write_config_artifact(
    out: str | Path,
    policy: Policy,
    *,
    task: str,
    command: str,
    revision: str,
    extra: dict[str, Any] | None = None,
) -> str:
    """Write `policy`'s config as artifact `out/` and return its content hash.

    `command` and `revision` are what made the config (the search that chose it);
    `extra` is JSON data the manifest carries beside them (e.g. the search's scores).
    ValueError for a learned policy: its artifact needs its weights (`telesocial train`).
    """
    # train.py's list of package versions, so both kinds of artifact record the same ones.
    from services.policy.train import package_versions

    if isinstance(policy, LearnedPolicy):
        raise ValueError(f"policy {policy.name!r} has weights: its artifact comes from training")
    clash = sorted(set(extra or {}) & {*_OWN, "format", "weights", "content_hash"})
    if clash:
        raise ValueError(f"extra manifest keys {clash} would replace the artifact's own")
    manifest: dict[str, Any] = {
        "policy": policy.name,
        "task": task,
        "config": policy.config_dict(),
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": command,
        "source_revision": revision,
        "versions": package_versions(),
        **(extra or {}),
    }
    return write_artifact(out, manifest, {})
