"""The JSON codec: round trips, finite-value checks, field-naming errors, JSON
Schema export, and the decoder fuzz that DESIGN.md asks for (bad bytes raise
SchemaError and nothing else)."""

from __future__ import annotations

import json
import math
import random
import re
from collections.abc import Callable, Iterator
from functools import cache
from typing import Any

import jsonschema
import msgspec
import msgspec.inspect as mi
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas.codec import decode, encode, json_schema, json_schema_bytes, type_for, validate
from schemas.errors import SchemaError
from schemas.messages import (
    MESSAGE_TYPES,
    Header,
    Message,
    SafetyStatus,
    Track,
    Tracks,
    TrialEvent,
    Twist,
)
from tests.strategies import NESTED_TYPES, message_strategy, random_message

TYPES = list(MESSAGE_TYPES.values())
IDS = [t.__name__ for t in TYPES]
FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _copy(message: Message) -> Message:
    """A deep copy, so that mutating it cannot touch a hypothesis example."""
    return decode(encode(message, check=False), type(message))


# --- round trip -----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", TYPES, ids=IDS)
@FAST
@given(data=st.data())
def test_round_trip_is_equal(kind: type[Message], data: st.DataObject) -> None:
    message = data.draw(message_strategy(kind))
    assert decode(encode(message), kind) == message


@pytest.mark.parametrize("kind", NESTED_TYPES, ids=lambda t: t.__name__)
@FAST
@given(data=st.data())
def test_nested_strategies_build_valid_values(kind: type[msgspec.Struct], data: st.DataObject):
    value = data.draw(message_strategy(kind))
    assert msgspec.convert(msgspec.to_builtins(value), kind) == value


def test_strategy_overrides_a_field() -> None:
    strategy = message_strategy(Tracks, header=st.just(Header(stamp=3.0, seq=7)))

    @FAST
    @given(strategy)
    def check(message: Tracks) -> None:
        assert message.header == Header(stamp=3.0, seq=7)

    check()
    with pytest.raises(TypeError, match="no field"):
        message_strategy(Tracks, bogus=st.none())


def test_encode_is_compact_json_with_every_field() -> None:
    twist = Twist(header=Header(stamp=1.5, seq=2), v=0.25, omega=-0.5, source="pilot")
    assert json.loads(encode(twist)) == {
        "header": {"stamp": 1.5, "seq": 2, "frame": "base_link"},
        "v": 0.25,
        "omega": -0.5,
        "source": "pilot",
        "policy": "",
        "artifact": "",
        "limits": [],
        "instance": "",
        "acts_on": None,
    }


def test_type_for_knows_every_schema_name_and_lists_them_otherwise() -> None:
    for name, kind in MESSAGE_TYPES.items():
        assert type_for(name) is kind
        assert kind.schema_name == name == f"telesocial.{kind.__name__}"
    with pytest.raises(SchemaError, match=r"known: telesocial\.Clock, telesocial\.Detections"):
        type_for("telesocial.Nope")


# --- finite values on encode ----------------------------------------------------------------


def _accepts_float(info: mi.Type) -> bool:
    if isinstance(info, mi.FloatType):
        return True
    return isinstance(info, mi.UnionType) and any(isinstance(t, mi.FloatType) for t in info.types)


def _member(info: mi.Type, value: Any) -> mi.Type:
    """The member of a union that `value` was built from."""
    if not isinstance(info, mi.UnionType):
        return info
    for t in info.types:
        if isinstance(t, mi.StructType) and isinstance(value, t.cls):
            return t
        if isinstance(t, mi.ListType) and isinstance(value, list):
            return t
        if isinstance(t, mi.DictType) and isinstance(value, dict):
            return t
    return info


def float_slots(
    value: Any, info: mi.Type, path: str = ""
) -> Iterator[tuple[str, Callable[[float], None]]]:
    """Every place in `value` where a bounded float is declared, as (JSON path, setter).

    The path is spelled the way SchemaError spells it: `tracks[0].rho`, and
    `data[...]` for a dict value.
    """
    info = _member(info, value)
    if isinstance(info, mi.StructType):
        for field in info.fields:
            child = getattr(value, field.name)
            child_path = f"{path}.{field.name}" if path else field.name
            if _accepts_float(field.type):
                yield child_path, lambda v, obj=value, name=field.name: setattr(obj, name, v)
            yield from float_slots(child, field.type, child_path)
    elif isinstance(info, mi.ListType):
        for i, item in enumerate(value):
            if _accepts_float(info.item_type):
                yield f"{path}[{i}]", lambda v, seq=value, i=i: seq.__setitem__(i, v)
            yield from float_slots(item, info.item_type, f"{path}[{i}]")
    elif isinstance(info, mi.DictType):
        for key, item in value.items():
            if _accepts_float(info.value_type):
                yield f"{path}[...]", lambda v, d=value, k=key: d.__setitem__(k, v)
            yield from float_slots(item, info.value_type, f"{path}[...]")


@pytest.mark.parametrize("kind", TYPES, ids=IDS)
@FAST
@given(data=st.data())
def test_non_finite_float_anywhere_is_rejected_naming_the_field(
    kind: type[Message], data: st.DataObject
) -> None:
    message = _copy(data.draw(message_strategy(kind)))
    slots = list(float_slots(message, mi.type_info(kind)))
    assert slots, f"{kind.__name__} has no finite field"  # every message has header.stamp
    path, setter = data.draw(st.sampled_from(slots), label="slot")
    bad = data.draw(st.sampled_from([math.nan, math.inf, -math.inf]), label="bad")
    setter(bad)
    with pytest.raises(SchemaError) as caught:
        encode(message)
    assert caught.value.field == path
    assert caught.value.type_name == kind.schema_name
    assert f"`{path}`" in str(caught.value)


@pytest.mark.parametrize("kind", TYPES, ids=IDS)
def test_every_finite_slot_of_a_full_message_rejects_nan(kind: type[Message]) -> None:
    """Exhaustive over the slots of one message with every field set."""
    template = random_message(kind, random.Random(kind.__name__))
    paths = [path for path, _ in float_slots(template, mi.type_info(kind))]
    assert "header.stamp" in paths
    for index, path in enumerate(paths):
        for bad in (math.nan, math.inf, -math.inf):
            message = _copy(template)
            _, setter = list(float_slots(message, mi.type_info(kind)))[index]
            setter(bad)
            with pytest.raises(SchemaError) as caught:
                encode(message)
            assert caught.value.field == path, (path, bad)


def test_encode_rejects_other_bad_values_naming_the_field() -> None:
    cases: list[tuple[Message, str]] = [
        (Twist(header=Header(stamp=-1.0), v=0, omega=0, source="x"), "header.stamp"),
        (Twist(header=Header(seq=-1), v=0, omega=0, source="x"), "header.seq"),
        (Twist(header=Header(), v=2e12, omega=0, source="x"), "v"),
        (Twist(header=Header(), v=0, omega=0, source="x" * 257), "source"),
        (Twist(header=Header(), v="fast", omega=0, source="x"), "v"),  # type: ignore[arg-type]
        (Twist(header=Header(), v=True, omega=0, source="x"), "v"),
        (Twist(header=Header(), v=0, omega=0, source="x", limits=["y" * 300]), "limits[0]"),
        (SafetyStatus(header=Header(), state="broken"), "state"),  # type: ignore[arg-type]
        (TrialEvent(header=Header(), kind="k", data={"k" * 300: 1}), "data"),
    ]
    for message, field in cases:
        with pytest.raises(SchemaError) as caught:
            encode(message)
        assert caught.value.field == field, (message, caught.value)


def test_validate_returns_an_equal_message_and_check_false_skips_it() -> None:
    twist = Twist(header=Header(), v=math.nan, omega=0, source="x")
    # Unchecked, JSON has no NaN: msgspec writes null, and the receiver rejects it.
    assert b'"v":null' in encode(twist, check=False)
    with pytest.raises(SchemaError, match="`v`"):
        decode(encode(twist, check=False), Twist)
    ok = Twist(header=Header(), v=1, omega=0, source="x")
    assert validate(ok) == ok


# --- decode errors name the field -----------------------------------------------------------

TRACK = (
    '{"id":1,"rho":1.0,"phi":0.1,"rho_dot":0,"phi_dot":0,"x":1,"y":0,'
    '"vx":0,"vy":0,"confidence":0.9,"age":1.5}'
)


@pytest.mark.parametrize(
    ("kind", "text", "field", "reason"),
    [
        (Tracks, '{"header":{"stamp":"now"}}', "header.stamp", "Expected `float`, got `str`"),
        (Tracks, '{"header":{"stamp":-1.0}}', "header.stamp", ">= 0.0"),
        (Tracks, '{"header":{"stamp":1e999}}', "header.stamp", "out of range"),
        (Tracks, '{"header":{"seq":1.5}}', "header.seq", "Expected `int`"),
        (Tracks, '{"header":{},"tracks":[{"id":1}]}', "tracks[0].rho", "missing required"),
        (
            Tracks,
            '{"header":{},"tracks":[' + TRACK.replace('"rho":1.0', '"rho":-2') + "]}",
            "tracks[0].rho",
            ">= 0.0",
        ),
        (
            Tracks,
            '{"header":{},"tracks":[' + TRACK + "," + TRACK.replace('"x":1', '"x":null') + "]}",
            "tracks[1].x",
            "got `null`",
        ),
        (Tracks, '{"header":{},"colour":"red"}', "colour", "unknown field"),
        (Tracks, '{"header":{"stamp":0,"clock":"sim"}}', "header.clock", "unknown field"),
        (Twist, '{"header":{},"v":0,"omega":0}', "source", "missing required field"),
        (Twist, '{"v":0,"omega":0,"source":"x"}', "header", "missing required field"),
        (Twist, '{"header":{},"v":0,"omega":0,"source":"x","limits":[1]}', "limits[0]", "str"),
        (SafetyStatus, '{"header":{},"state":"asleep"}', "state", "Invalid enum value"),
        (SafetyStatus, '{"header":{},"state":"ok","counters":{"a":-1}}', "counters[...]", ">="),
        (TrialEvent, '{"header":{},"kind":"k","data":{"a":[1]}}', "data[...]", "got `array`"),
        (TrialEvent, '{"header":{},"kind":"k","data":{"' + "k" * 257 + '":1}}', "data", "key"),
        (Tracks, "[]", "", "Expected `object`, got `array`"),
        (Tracks, '{"header":', "", "truncated"),
        (Tracks, "not json", "", "malformed"),
    ],
)
def test_decode_error_names_the_field(
    kind: type[Message], text: str, field: str, reason: str
) -> None:
    with pytest.raises(SchemaError) as caught:
        decode(text.encode(), kind)
    error = caught.value
    assert error.field == field
    assert reason in error.reason
    assert error.type_name == kind.schema_name
    assert str(error).startswith(kind.schema_name)
    if field:
        assert f"field `{field}`" in str(error)
    assert "at `$" not in error.reason  # the path moved out of the reason
    assert isinstance(error, ValueError)


def test_decode_of_something_not_bytes_is_a_schema_error() -> None:
    with pytest.raises(SchemaError):
        decode(None, Tracks)  # type: ignore[arg-type]


# --- JSON Schema ----------------------------------------------------------------------------


@cache
def _validator(kind: type[Message]) -> jsonschema.Draft202012Validator:
    schema = json_schema(kind)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.mark.parametrize("kind", TYPES, ids=IDS)
def test_json_schema_is_a_valid_draft_2020_12_document(kind: type[Message]) -> None:
    schema = json_schema(kind)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["$id"] == schema["title"] == kind.schema_name
    assert json.loads(json_schema_bytes(kind)) == schema
    _validator(kind)


@pytest.mark.parametrize("kind", TYPES, ids=IDS)
@FAST
@given(data=st.data())
def test_json_schema_accepts_every_encoded_message(
    kind: type[Message], data: st.DataObject
) -> None:
    message = data.draw(message_strategy(kind))
    _validator(kind).validate(json.loads(encode(message)))


@pytest.mark.parametrize("kind", TYPES, ids=IDS)
def test_json_schema_rejects_what_the_decoder_rejects(kind: type[Message]) -> None:
    good = json.loads(encode(random_message(kind, random.Random(1))))
    validator = _validator(kind)
    validator.validate(good)
    bad_cases = [
        {**good, "unknown_field": 1},
        {**good, "header": {**good["header"], "stamp": -1.0}},
        {**good, "header": {**good["header"], "frame": "f" * 257}},
        {k: v for k, v in good.items() if k != "header"},
    ]
    for bad in bad_cases:
        assert not validator.is_valid(bad), bad
        with pytest.raises(SchemaError):
            decode(json.dumps(bad).encode(), kind)


def test_json_schema_returns_a_copy_that_cannot_change_the_mcap_schema() -> None:
    before = json_schema_bytes(Tracks)
    schema = json_schema(Tracks)
    schema["$defs"]["Track"]["properties"].clear()
    schema["title"] = "changed"
    assert json_schema_bytes(Tracks) == before


def test_track_schema_carries_the_papers_observation() -> None:
    props = json_schema(Tracks)["$defs"]["Track"]["properties"]
    for name in ("rho", "phi", "rho_dot", "phi_dot", "is_target", "id", "x", "y", "vx", "vy"):
        assert name in props
    assert {"confidence", "age"} <= set(props)
    assert Track.__struct_fields__[0] == "id"


# --- fuzz: bad bytes into every decoder -----------------------------------------------------

FUZZ_INPUTS = 10_000
FUZZ_SEED = 20_240_611
#: Numbers and literals that are out of range, not JSON, or the wrong type.
BAD_NUMBERS = [
    b"1e999", b"-1e999", b"1e-999", b"NaN", b"-NaN", b"Infinity", b"-Infinity", b"inf",
    b"1000000000001", b"-1000000000001", b"-1", b"-0", b"18446744073709551616",
    b"1" * 400, b"0x10", b"01", b"1.", b".5", b"--1", b"1e", b"+1", b'"1"', b"true",
    b"null", b"[]", b"{}", b"1.5e308", b"4.9e-324", b"9" * 30 + b".5",
]  # fmt: skip
BAD_STRINGS = [
    b'"' + b"x" * 300 + b'"', b'"' + b"x" * 5000 + b'"', b'"\xff\xfe"', b'"\xc3"',
    b'"\\ud800"', b'"\\udfff\\ud800"', b'"\\u0000"', b'"\x01\x1f"', b'"\\x41"', b'"\\u12"',
    b'"unterminated', b'""', b"''", b'"\\"',
]  # fmt: skip
TOKENS = [b"{", b"}", b"[", b"]", b":", b",", b'"', b"\\", b" ", b"\n", b"null", b"0", b"-"]
_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


def _seeds(rng: random.Random) -> list[bytes]:
    """Valid encodings of every type, to be mutated."""
    return [encode(random_message(kind, rng)) for kind in TYPES for _ in range(8)]


def _splice(rng: random.Random, data: bytes, pattern: re.Pattern[bytes], choices: list[bytes]):
    spans = [m.span() for m in pattern.finditer(data)]
    if not spans:
        return data + rng.choice(choices)
    start, end = rng.choice(spans)
    return data[:start] + rng.choice(choices) + data[end:]


def _mutate(rng: random.Random, data: bytes, seeds: list[bytes]) -> bytes:
    op = rng.randrange(12)
    n = len(data)
    if op == 0:  # bit flips
        out = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(n)
            out[i] ^= 1 << rng.randrange(8)
        return bytes(out)
    if op == 1:  # truncation
        return data[: rng.randrange(n)]
    if op == 2:  # insert random bytes
        i = rng.randrange(n + 1)
        return data[:i] + rng.randbytes(rng.randint(1, 8)) + data[i:]
    if op == 3:  # delete a range
        i = rng.randrange(n)
        return data[:i] + data[i + rng.randint(1, 16) :]
    if op == 4:  # a number becomes something out of range or not JSON
        return _splice(rng, data, _NUMBER, BAD_NUMBERS)
    if op == 5:  # a string becomes too long, not UTF-8, or broken
        return _splice(rng, data, _STRING, BAD_STRINGS)
    if op == 6:  # a value becomes a structural token
        return _splice(rng, data, _NUMBER if rng.random() < 0.5 else _STRING, TOKENS)
    if op == 7:  # deep nesting, bare or inside a field
        depth = rng.choice([10, 100, 1000, 10_000, 30_000])
        opener = rng.choice([b"[", b'{"a":', b'{"header":', b'{"tracks":['])
        inner = opener * depth
        return inner if rng.random() < 0.5 else data[:-1] + b',"x":' + inner + b"}"
    if op == 8:  # splice two encodings (maybe of different types)
        other = rng.choice(seeds)
        return data[: rng.randrange(n)] + other[rng.randrange(len(other)) :]
    if op == 9:  # a duplicated or an extra key
        return data[:-1] + rng.choice([b',"header":{}', b',"extra":1', b',"":null', b",}"]) + b"}"
    if op == 10:  # trailing garbage or whitespace
        return data + rng.choice([b" ", b"\x00", b"}", b"{}", b"\n\n", b"garbage"])
    i = rng.randrange(n)  # op 11: case changes: "True", "NULL", "Header"
    j = i + rng.randint(1, 12)
    return data[:i] + data[i:j].swapcase() + data[j:]


def fuzz_inputs(count: int, seed: int) -> Iterator[bytes]:
    """`count` byte strings: random bytes, token soup, and mutations of valid encodings."""
    rng = random.Random(seed)
    seeds = _seeds(rng)
    for _ in range(count):
        kind = rng.random()
        if kind < 0.10:
            yield rng.randbytes(rng.randint(0, 256))
        elif kind < 0.15:
            yield b"".join(rng.choice(TOKENS + BAD_NUMBERS[:8]) for _ in range(rng.randint(1, 40)))
        elif kind < 0.18:
            yield rng.choice(seeds)  # valid, for one type: the rest must still reject it
        else:
            data = rng.choice(seeds)
            for _ in range(rng.choice([1, 1, 1, 2, 3])):
                data = _mutate(rng, data, seeds) or b" "
            yield data


def test_fuzz_decoders_raise_only_schema_error(record_property: Callable[..., None]) -> None:
    """10,000 inputs into every decoder: each accepted or SchemaError, nothing else.

    What a decoder accepts must also be a valid message: validated encode
    works and decodes back equal, so nothing bad hides behind a lenient decode.
    """
    counts = {kind.__name__: {"accepted": 0, "rejected": 0} for kind in TYPES}
    failures: list[str] = []
    inputs = 0
    for data in fuzz_inputs(FUZZ_INPUTS, FUZZ_SEED):
        inputs += 1
        for kind in TYPES:
            try:
                message = decode(data, kind)
            except SchemaError as exc:
                counts[kind.__name__]["rejected"] += 1
                if exc.type_name != kind.schema_name:
                    failures.append(f"{kind.__name__}: wrong type name in {exc!r}")
                continue
            except Exception as exc:  # the bug this test exists to find
                failures.append(f"{kind.__name__}: {type(exc).__name__}: {exc} <- {data[:80]!r}")
                continue
            counts[kind.__name__]["accepted"] += 1
            if decode(encode(message), kind) != message:
                failures.append(f"{kind.__name__}: accepted {data[:80]!r} does not round trip")
    total = sum(c["accepted"] + c["rejected"] for c in counts.values())
    report = "\n".join(
        f"  {name:16} accepted {c['accepted']:6}  rejected {c['rejected']:6}"
        for name, c in counts.items()
    )
    print(f"\nfuzz: {inputs} inputs x {len(TYPES)} decoders = {total} decodes\n{report}")
    record_property("fuzz_counts", json.dumps(counts))
    assert not failures, "\n".join(failures[:20])
    assert inputs == FUZZ_INPUTS
    assert total == FUZZ_INPUTS * len(TYPES)
    assert all(c["rejected"] > FUZZ_INPUTS // 2 for c in counts.values())
    assert all(c["accepted"] > 0 for c in counts.values())  # the seeds really are valid


def test_fuzz_inputs_are_deterministic_and_varied() -> None:
    first = list(fuzz_inputs(200, FUZZ_SEED))
    assert first == list(fuzz_inputs(200, FUZZ_SEED))
    assert len(set(first)) > 150
    assert any(len(data) > 10_000 for data in fuzz_inputs(2000, FUZZ_SEED))  # deep nesting
