"""Policy artifacts: a directory that describes itself, loadable from the files alone.

```
ARTIFACT/
  manifest.json   policy, task, config, normalisation, dataset hash, split, metrics,
                  the weights' table of arrays, and content_hash
  weights.npz     numeric arrays only (numpy's .npz, read with allow_pickle=False)
```

No pickle anywhere: the weights are plain numeric arrays (torch state dicts and
gradient-boosted trees alike are flattened into them), so loading an artifact
cannot run code from it. `content_hash` is the SHA-256 of the canonical JSON of
the manifest without that field, a NUL byte, and the bytes of weights.npz: a
changed, truncated or swapped file no longer matches, and the policy's
`artifact` attribute (carried in every `Twist` it produces) names exactly what ran.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from telesocial.errors import TelesocialError

FORMAT = "telesocial.policy.artifact/1"
MANIFEST = "manifest.json"
WEIGHTS = "weights.npz"


class ArtifactError(TelesocialError):
    """An artifact that is missing, corrupt or does not match its own manifest."""


def canonical_json(data: Any) -> bytes:
    """Sorted keys, no spaces, UTF-8: the bytes the content hash is taken of."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()


def content_hash(manifest: dict[str, Any], weights: bytes) -> str:
    """SHA-256 (hex) of the manifest without `content_hash`, a NUL, and the weights' bytes."""
    body = {k: v for k, v in manifest.items() if k != "content_hash"}
    digest = hashlib.sha256(canonical_json(body))
    digest.update(b"\0")
    digest.update(weights)
    return digest.hexdigest()


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    for name, array in arrays.items():
        if not isinstance(array, np.ndarray) or array.dtype == object:
            raise ValueError(f"weights array {name!r} must be a numeric ndarray")
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]
    return buffer.getvalue()


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_artifact(out: str | Path, manifest: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    """Write `out/` (created if needed) and return its content hash.

    `manifest` is JSON data; `format`, `weights` and `content_hash` are filled in here.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    weights = _npz_bytes(arrays)
    full = {k: v for k, v in manifest.items() if k != "content_hash"}
    full["format"] = FORMAT
    full["weights"] = {
        "file": WEIGHTS,
        "bytes": len(weights),
        "arrays": {
            name: {"shape": list(a.shape), "dtype": str(a.dtype)} for name, a in arrays.items()
        },
    }
    full["content_hash"] = content_hash(full, weights)
    # Weights first: a crash in between leaves a manifest-less (so invalid) directory,
    # never an old manifest that vouches for new weights.
    manifest_path = out / MANIFEST
    if manifest_path.exists():
        manifest_path.unlink()
    _atomic_write(out / WEIGHTS, weights)
    _atomic_write(manifest_path, json.dumps(full, indent=2, sort_keys=True).encode() + b"\n")
    return full["content_hash"]


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The manifest of artifact directory `path`, parsed but not verified."""
    path = Path(path)
    if not path.is_dir():
        raise ArtifactError(f"{path}: not an artifact directory (it does not exist or is a file)")
    manifest_path = path / MANIFEST
    try:
        text = manifest_path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ArtifactError(f"{path}: no {MANIFEST} (not an artifact, or half-written)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{manifest_path}: unreadable: {exc}") from None
    try:
        manifest = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"{manifest_path}: not valid JSON: {exc}") from None
    if not isinstance(manifest, dict):
        raise ArtifactError(f"{manifest_path}: expected a JSON object")
    if manifest.get("format") != FORMAT:
        raise ArtifactError(
            f"{manifest_path}: format {manifest.get('format')!r}, expected {FORMAT!r}"
        )
    for key, kind in (("policy", str), ("content_hash", str), ("config", dict), ("weights", dict)):
        if not isinstance(manifest.get(key), kind):
            raise ArtifactError(f"{manifest_path}: {key!r} missing or not a {kind.__name__}")
    return manifest


def read_artifact(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(manifest, arrays) of artifact `path`, verified against its content hash."""
    path = Path(path)
    manifest = read_manifest(path)
    weights_path = path / WEIGHTS
    try:
        weights = weights_path.read_bytes()
    except FileNotFoundError:
        raise ArtifactError(f"{path}: no {WEIGHTS}") from None
    except OSError as exc:
        raise ArtifactError(f"{weights_path}: unreadable: {exc}") from None
    actual = content_hash(manifest, weights)
    if actual != manifest["content_hash"]:
        raise ArtifactError(
            f"{path}: content hash mismatch: the manifest says {manifest['content_hash'][:16]}…, "
            f"the files hash to {actual[:16]}… (modified, truncated or mixed up files)"
        )
    try:
        with np.load(io.BytesIO(weights), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise ArtifactError(f"{weights_path}: not a readable .npz of arrays: {exc}") from None
    table = manifest["weights"].get("arrays", {})
    if not isinstance(table, dict) or sorted(table) != sorted(arrays):
        raise ArtifactError(
            f"{path}: weights hold {sorted(arrays)}, the manifest lists {sorted(table)}"
        )
    for name, array in arrays.items():
        entry = table[name]
        if not isinstance(entry, dict) or list(array.shape) != entry.get("shape"):
            raise ArtifactError(f"{path}: array {name!r} is {list(array.shape)}, manifest {entry}")
    return manifest, arrays


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()
