"""`telesocial policy` replies as a person reads them (`--json` keeps the raw reply)."""

from __future__ import annotations

from services.policy.control_cli import describe, shown


def test_status_names_the_artifact_directory_not_a_bare_hash() -> None:
    text = describe(
        {
            "op": "status",
            "active": "dbsoc",
            "active_artifact": "51be812616473155",
            "active_path": "models/dbsoc-group",
            "shadow": "",
            "ticks": 120,
            "latency_p50_ms": 1.24,
            "latency_p99_ms": 3.5,
            "swaps": 1,
            "last_swap": "hardcoded -> dbsoc",
            "kept_warm": ["hardcoded"],
        }
    )
    assert "active   dbsoc@models/dbsoc-group (51be8126)" in text
    assert "shadow   —" in text and "p99 3.5 ms" in text and "warm     hardcoded" in text
    assert "{" not in text  # not JSON


def test_swaps_and_listing() -> None:
    swapped = describe(
        {
            "op": "use",
            "changed": True,
            "active": "lstm",
            "active_artifact": "9c1d00aa",
            "active_path": "models/lstm-group",
            "warmup_steps": 412,
            "exact": True,
            "latency_ms": 701.3,
        }
    )
    assert (
        swapped == "now active: lstm@models/lstm-group (9c1d00aa), warmed up on 412 steps; 701.3 ms"
    )
    assert "already active" in describe({"op": "use", "changed": False, "active": "hardcoded"})
    listing = describe(
        {
            "op": "list",
            "policies": [{"name": "gbr"}],
            "model_dir": "models",
            "artifacts": [
                {
                    "policy": "gbr",
                    "artifact": "gbr-group",
                    "task": "group",
                    "content_hash": "abcdef0123",
                }
            ],
        }
    )
    assert "gbr@gbr-group" in listing and "abcdef01" in listing
    assert shown("hardcoded", "", "") == "hardcoded" and shown("", "", "") == "—"
