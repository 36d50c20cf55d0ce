"""The project's error root, and the one error a decoder or validating encoder raises.

`TelesocialError` lives here, in the package that imports nothing else of the
project, so that every package can derive from it (telesocial.errors names it
too).
"""

from __future__ import annotations

import re

_PATH = re.compile(r"at `\$(?P<path>[^`]*)`")
#: msgspec words a bad object key (too long, say) as "at `key` in `$.data`".
_KEY_PATH = re.compile(r"at `key` in `\$(?P<path>[^`]*)`")


class TelesocialError(Exception):
    """The root of every error telesocial raises on purpose: `except TelesocialError`
    catches any of them. Each keeps the built-in base its callers rely on as well
    (SchemaError and ConfigError are ValueErrors, RouterError a RuntimeError)."""


class SchemaError(TelesocialError, ValueError):
    """Bytes or a value that do not fit a message type.

    `field` is the JSON path of the offending field ("header.stamp",
    "tracks[0].rho"), "" for the message as a whole (not JSON, wrong top-level
    type, wrong encoding). `type_name` is the schema name that was expected.
    """

    def __init__(self, type_name: str, field: str, reason: str) -> None:
        self.type_name = type_name
        self.field = field
        self.reason = reason
        where = f" field `{field}`" if field else ""
        super().__init__(f"{type_name}{where}: {reason}")

    @classmethod
    def from_msgspec(cls, type_name: str, exc: Exception) -> SchemaError:
        text = str(exc)
        match = _PATH.search(text)
        field = match.group("path").lstrip(".") if match else ""
        reason = _PATH.sub("", text).rstrip(" -")
        key = None if match else _KEY_PATH.search(text)
        if key:
            field = key.group("path").lstrip(".")
            reason = _KEY_PATH.sub("", text).rstrip(" -") + " (an object key)"
        # msgspec names an unknown or missing field in the text, not in the path.
        unknown = re.search(r"(?:unknown|missing required) field `([^`]*)`", text)
        if unknown:
            field = f"{field}.{unknown.group(1)}" if field else unknown.group(1)
        return cls(type_name, field, reason)
