"""JSON codec for wire messages: strict decode, validated encode, JSON Schema.

JSON rather than a binary format so that any Zenoh client, in any language,
can read and write telesocial topics; msgspec keeps it fast and strict.
"""

from __future__ import annotations

import copy
from functools import cache
from typing import Any, Generic, TypeVar

import msgspec

from schemas.errors import SchemaError
from schemas.messages import MESSAGE_TYPES, Message

M = TypeVar("M", bound=Message)

_encoder = msgspec.json.Encoder()


@cache
def _decoder(message_type: type[M]) -> msgspec.json.Decoder[M]:
    return msgspec.json.Decoder(message_type)


def validate(message: M) -> M:
    """Check every field of `message` against its type; raise SchemaError.

    Python construction does not validate, and JSON encoding would turn NaN
    into null, so a bad value is caught here, at the sender, naming the field.
    """
    kind = type(message)
    try:
        return msgspec.convert(msgspec.to_builtins(message), kind)
    except (msgspec.ValidationError, TypeError, ValueError) as exc:
        raise SchemaError.from_msgspec(kind.schema_name, exc) from None


def encode(message: Message, *, check: bool = True) -> bytes:
    """Encode to JSON bytes, validating first unless `check` is False."""
    if check:
        validate(message)
    return _encoder.encode(message)


class Decoder(Generic[M]):
    """`decode` for one message type, bound once: a subscriber keeps one, so that a
    message costs the msgspec decode alone (no cache lookup by type)."""

    __slots__ = ("_decode", "type")

    def __init__(self, message_type: type[M]) -> None:
        self.type = message_type
        self._decode = _decoder(message_type).decode

    def decode(self, data: bytes | bytearray | memoryview) -> M:
        """Decode JSON bytes into the type; anything else raises SchemaError."""
        try:
            return self._decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise SchemaError.from_msgspec(self.type.schema_name, exc) from None
        except (TypeError, ValueError, RecursionError) as exc:
            # Not bytes at all, or input pathological enough to trip the parser.
            reason = str(exc) or type(exc).__name__
            raise SchemaError(self.type.schema_name, "", reason) from None


@cache
def decoder(message_type: type[M]) -> Decoder[M]:
    """The (one) bound Decoder of a message type."""
    return Decoder(message_type)


def decode(data: bytes | bytearray | memoryview, message_type: type[M]) -> M:
    """Decode JSON bytes into `message_type`; anything else raises SchemaError."""
    return decoder(message_type).decode(data)


def type_for(schema_name: str) -> type[Message]:
    """The message type of a schema name; SchemaError names the known ones."""
    try:
        return MESSAGE_TYPES[schema_name]
    except KeyError:
        known = ", ".join(sorted(MESSAGE_TYPES))
        raise SchemaError(schema_name, "", f"unknown schema; known: {known}") from None


@cache
def _json_schema(message_type: type[Message]) -> dict[str, Any]:
    schema = msgspec.json.schema(message_type)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = message_type.schema_name
    schema["title"] = message_type.schema_name
    return schema


def json_schema(message_type: type[Message]) -> dict[str, Any]:
    """A self-contained JSON Schema document (draft 2020-12) for the type.

    A deep copy: the cached document is also what MCAP schema records carry,
    so a caller editing the result must not change them.
    """
    return copy.deepcopy(_json_schema(message_type))


def json_schema_bytes(message_type: type[Message]) -> bytes:
    """The JSON Schema document as compact JSON bytes, e.g. for an MCAP schema record."""
    return _encoder.encode(_json_schema(message_type))
