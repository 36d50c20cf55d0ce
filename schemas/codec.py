"""JSON codec for wire messages: strict decode, validated encode, JSON Schema.

JSON rather than a binary format so that any Zenoh client, in any language,
can read and write telesocial topics; msgspec keeps it fast and strict.

A decoder first compares the payload's length with `max_payload` of its type, the
most bytes a message within every bound of schemas/messages.py can take in our
encoder's compact JSON: msgspec checks an array's length only once it has parsed
the array, so this cheap check is what keeps a forged million-track message from
being parsed at all.
"""

from __future__ import annotations

import copy
from functools import cache
from typing import Any, Generic, TypeVar

import msgspec
import msgspec.inspect as mi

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


# -- the most bytes a message can take -------------------------------------------------

#: The longest float msgspec writes: "-2.2250738585072014e-308" (sign, 17 digits,
#: the point, a 3-digit exponent).
_FLOAT_BYTES = 24
#: The most bytes one character of a string takes: a control character is written
#: as `\u00XX`; UTF-8 needs at most 4.
_CHAR_BYTES = 6


@cache
def max_payload(message_type: type[Message]) -> int:
    """The most bytes `encode` can make of a valid `message_type`: every string at its
    bound in the widest escapes, every array and mapping full, every number at its
    longest. A payload longer than this is not one of ours: `Decoder` refuses it
    unparsed. TypeError if some field has no bound (an unbounded field has no most).
    """
    return _most_bytes(mi.type_info(message_type), message_type.__name__)


def _most_bytes(info: mi.Type, path: str) -> int:
    if isinstance(info, mi.StructType):
        return _struct_bytes(info, path)
    if isinstance(info, mi.UnionType):
        return max(_most_bytes(member, path) for member in info.types)
    if isinstance(info, (mi.ListType, mi.DictType)):
        return _container_bytes(info, path)
    if isinstance(info, mi.StrType):
        return 2 + _CHAR_BYTES * _bound(info.max_length, path, "max_length")
    if isinstance(info, mi.IntType):
        low, high = _bound(info.ge, path, "lower bound"), _bound(info.le, path, "upper bound")
        return max(len(str(low)), len(str(high)))
    if isinstance(info, mi.FloatType):
        return _FLOAT_BYTES
    if isinstance(info, mi.LiteralType):
        return max(len(_encoder.encode(value)) for value in info.values)
    if isinstance(info, mi.BoolType):
        return len(b"false")
    if isinstance(info, mi.NoneType):
        return len(b"null")
    raise TypeError(f"{path}: no byte bound for {info!r}; extend schemas/codec.py")


def _struct_bytes(info: mi.StructType, path: str) -> int:
    # {"name":value,...}: our encoder writes every field, defaults included.
    fields = [
        len(_encoder.encode(f.encode_name)) + 1 + _most_bytes(f.type, f"{path}.{f.name}")
        for f in info.fields
    ]
    return 2 + sum(fields) + max(len(fields) - 1, 0)


def _container_bytes(info: mi.ListType | mi.DictType, path: str) -> int:
    items = _bound(info.max_length, path, "max_length")
    if isinstance(info, mi.ListType):
        item = _most_bytes(info.item_type, f"{path}[]")
    else:  # "key":value
        item = _most_bytes(info.key_type, f"{path}{{}}") + 1
        item += _most_bytes(info.value_type, f"{path}[...]")
    return 2 + items * item + max(items - 1, 0)


def _bound(value: int | float | None, path: str, what: str) -> int:
    if value is None:
        raise TypeError(f"{path} has no {what}: every field of a message needs a bound")
    return int(value)


class Decoder(Generic[M]):
    """`decode` for one message type, bound once: a subscriber keeps one, so that a
    message costs the msgspec decode alone (no cache lookup by type) and a length check."""

    __slots__ = ("_decode", "max_bytes", "type")

    def __init__(self, message_type: type[M]) -> None:
        self.type = message_type
        self._decode = _decoder(message_type).decode
        #: Longer payloads are refused unparsed (`max_payload`).
        self.max_bytes = max_payload(message_type)

    def decode(self, data: bytes | bytearray | memoryview) -> M:
        """Decode JSON bytes into the type; anything else raises SchemaError."""
        try:
            if len(data) <= self.max_bytes:
                return self._decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise SchemaError.from_msgspec(self.type.schema_name, exc) from None
        except (TypeError, ValueError, RecursionError) as exc:
            # Not bytes at all, or input pathological enough to trip the parser.
            reason = str(exc) or type(exc).__name__
            raise SchemaError(self.type.schema_name, "", reason) from None
        raise SchemaError(
            self.type.schema_name,
            "",
            f"payload of {len(data)} bytes is over the {self.max_bytes} bytes a message "
            "within the schema's bounds can take",
        )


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
