"""Bounds on every array, mapping and string of the messages (issue 35, least privilege).

Every bounded field at its bound decodes and one more is a SchemaError naming the
field and the bound; a payload longer than any valid message is refused before it
is parsed; docs/DESIGN.md's table of bounds is the schema's; and, live, a forged
oversized `perception/tracks` put to the real safety service is counted in its
stats (and so in `telesocial top`'s REJ) while the service keeps running.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import msgspec.inspect as mi
import pytest
import zenoh

from schemas.codec import Decoder, decode, encode, max_payload, validate
from schemas.errors import SchemaError
from schemas.messages import (
    MAX_TRACKS,
    MESSAGE_TYPES,
    Header,
    Message,
    Track,
    Tracks,
)
from telesocial.monitor import TopModel, render_top
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import LOADED, wait_for

ROOT = Path(__file__).resolve().parent.parent
DESIGN_MD = ROOT / "docs" / "DESIGN.md"
TYPES = list(MESSAGE_TYPES.values())
IDS = [t.__name__ for t in TYPES]

# --- a message with every bounded field at its bound ----------------------------------------

#: Union members, the fullest first: an optional list is built as a list, not None.
_FULLEST = (mi.StructType, mi.ListType, mi.DictType, mi.StrType, mi.IntType, mi.FloatType)


def _member(info: mi.UnionType) -> mi.Type:
    for kind in _FULLEST:
        for member in info.types:
            if isinstance(member, kind):
                return member
    return info.types[0]


def _key(i: int, length: int) -> str:
    """The i-th distinct key of exactly `length` characters."""
    return str(i).rjust(length, "k")


def full(info: mi.Type, char: str = "a") -> Any:
    """Builtins (JSON-able) of a valid value with every array, mapping and string at its
    bound, strings made of `char`."""
    if isinstance(info, mi.StructType):
        return {f.encode_name: full(f.type, char) for f in info.fields}
    if isinstance(info, mi.UnionType):
        return full(_member(info), char)
    if isinstance(info, mi.ListType):
        return [full(info.item_type, char) for _ in range(info.max_length)]
    if isinstance(info, mi.DictType):
        length = info.key_type.max_length
        return {_key(i, length): full(info.value_type, char) for i in range(info.max_length)}
    if isinstance(info, mi.StrType):
        return char * info.max_length
    if isinstance(info, mi.IntType):
        return info.le
    if isinstance(info, mi.FloatType):
        return info.ge if info.ge is not None else 0.0
    if isinstance(info, mi.LiteralType):
        return max(info.values, key=lambda v: len(json.dumps(v)))
    if isinstance(info, mi.BoolType):
        return False
    return None


def _raw(value: Any) -> bytes:
    return msgspec.json.encode(value)


# --- every bounded slot, and how to go one past it ------------------------------------------

#: One bounded place in a value: msgspec's path to it, its bound, and a function that
#: makes it hold one more (item, entry or character).
Slot = tuple[str, int, Callable[[], None]]


def slots(info: mi.Type, value: Any, path: str = "") -> Iterator[Slot]:
    """Every bounded array, mapping, string and mapping key in `value`, the first item
    of each array and mapping standing for the others."""
    if isinstance(info, mi.UnionType):
        yield from slots(_member(info), value, path)
    elif isinstance(info, mi.StructType):
        for f in info.fields:
            child = f"{path}.{f.name}" if path else f.name
            yield from _slots_at(f.type, value, f.encode_name, child)
    elif isinstance(info, mi.ListType) and value:
        yield from _slots_at(info.item_type, value, 0, f"{path}[0]")
    elif isinstance(info, mi.DictType) and value:
        # msgspec names a bad key by its mapping's path, adding "(an object key)".
        yield path, info.key_type.max_length, lambda: _lengthen_a_key(value)
        yield from _slots_at(info.value_type, value, next(iter(value)), f"{path}[...]")


def _slots_at(info: mi.Type, parent: Any, name: Any, path: str) -> Iterator[Slot]:
    member = _member(info) if isinstance(info, mi.UnionType) else info
    if isinstance(member, (mi.ListType, mi.DictType, mi.StrType)):
        yield path, member.max_length, lambda: _grow(parent, name)
    yield from slots(member, parent[name], path)


def _grow(parent: Any, name: Any) -> None:
    held = parent[name]
    if isinstance(held, str):
        parent[name] = held + "a"
    elif isinstance(held, list):
        held.append(copy.deepcopy(held[0]))
    else:
        first = next(iter(held))
        held[_key(len(held), len(first))] = copy.deepcopy(held[first])


def _lengthen_a_key(mapping: dict[str, Any]) -> None:
    first = next(iter(mapping))
    mapping[first + "k"] = mapping.pop(first)


def _cases() -> Iterator[tuple[type[Message], str, int]]:
    """(type, path, n): the n-th slot at that path (a mapping's entries, then its keys)."""
    for kind in TYPES:
        paths = [path for path, _, _ in slots(mi.type_info(kind), full(mi.type_info(kind)))]
        for i, path in enumerate(paths):
            yield kind, path, paths[:i].count(path)


CASES = list(_cases())


def test_every_message_has_its_header_frame_and_the_arrays_of_the_issue_as_cases() -> None:
    paths = {(kind.__name__, path) for kind, path, _ in CASES}
    for expected in [
        ("Detections", "detections"),
        ("Detections", "detections[0].appearance"),
        ("Tracks", "tracks"),
        ("SimTruth", "people"),
        ("SimTruth", "clutter"),
        ("PolicyInput", "pixels"),
        ("TrialEvent", "message"),
        ("TrialEvent", "data"),
        ("TrialEvent", "data[...]"),
        ("Feedback", "note"),
        ("Twist", "limits[0]"),
    ]:
        assert expected in paths
    assert all((kind.__name__, "header.frame") in paths for kind in TYPES)


@pytest.mark.parametrize("kind", TYPES, ids=IDS)
def test_every_bound_reached_at_once_decodes_and_validates(kind: type[Message]) -> None:
    value = full(mi.type_info(kind))
    message = decode(_raw(value), kind)
    assert msgspec.to_builtins(validate(message)) == value
    assert len(encode(message)) <= max_payload(kind)


@pytest.mark.parametrize(
    ("kind", "path", "n"), CASES, ids=[f"{k.__name__}.{p}-{n}" for k, p, n in CASES]
)
def test_one_past_a_bound_is_refused_naming_the_field_and_the_bound(
    kind: type[Message], path: str, n: int
) -> None:
    value = full(mi.type_info(kind))
    _, bound, grow = [slot for slot in slots(mi.type_info(kind), value) if slot[0] == path][n]
    grow()
    with pytest.raises(SchemaError) as caught:
        decode(_raw(value), kind)
    error = caught.value
    assert error.type_name == kind.schema_name
    assert error.field == path
    assert f"length <= {bound}" in error.reason
    assert ("(an object key)" in error.reason) == (n == 1)


# --- the payload cap -------------------------------------------------------------------------

#: Floats msgspec writes longest: 17 significant digits and a 3-digit exponent.
WIDE_FLOATS = [-2.2250738585072014e-308, 2.2250738585072014e-308, -1.2345678901234567e-300]


def worst(info: mi.Type) -> Any:
    """The longest encoding a valid value can have: `full`, every character one that is
    escaped as \\u00XX, every float and int written at its longest."""
    if isinstance(info, mi.FloatType):
        low = -math.inf if info.ge is None else info.ge
        high = math.inf if info.le is None else info.le
        # Just inside a bound, a float needs all its 17 digits.
        near = [math.nextafter(low, high), math.nextafter(high, low)]
        fits = [x for x in [*WIDE_FLOATS, *near] if low <= x <= high and math.isfinite(x)]
        return max(fits, key=lambda x: len(msgspec.json.encode(x)))
    if isinstance(info, mi.IntType):
        return max((info.ge, info.le), key=lambda x: len(str(x)))
    if isinstance(info, mi.StructType):
        return {f.encode_name: worst(f.type) for f in info.fields}
    if isinstance(info, mi.UnionType):
        return worst(_member(info))
    if isinstance(info, mi.ListType):
        return [worst(info.item_type) for _ in range(info.max_length)]
    if isinstance(info, mi.DictType):
        length = info.key_type.max_length
        keys = [_key(i, length).replace("k", "\x01") for i in range(info.max_length)]
        return {key: worst(info.value_type) for key in keys}
    return full(info, char="\x01")


def test_one_character_never_takes_more_than_six_bytes() -> None:
    """The cap counts 6 bytes a character (`\\u00XX`): no code point takes more."""
    chars = [chr(c) for c in range(0x10000) if not 0xD800 <= c < 0xE000]
    chars += [chr(c) for c in range(0x10000, 0x110000, 0x101)]
    assert max(len(msgspec.json.encode(c)) - 2 for c in chars) == 6
    assert max(len(msgspec.json.encode(x)) for x in WIDE_FLOATS) == 24


@pytest.mark.parametrize("kind", TYPES, ids=IDS)
def test_the_widest_valid_message_fits_the_cap_and_nearly_fills_it(kind: type[Message]) -> None:
    """The cap is an upper bound on every valid message (none is refused by it) and not
    a loose one: a message at every bound in the widest spelling comes within 1 %."""
    message = msgspec.convert(worst(mi.type_info(kind)), kind)
    payload = encode(message)
    cap = max_payload(kind)
    assert cap * 0.99 <= len(payload) <= cap
    assert decode(payload, kind) == message


def test_a_payload_one_byte_over_the_cap_is_refused_before_parsing() -> None:
    cap = max_payload(Tracks)
    small = encode(Tracks(header=Header()))
    assert decode(small + b" " * (cap - len(small)), Tracks) == Tracks(header=Header())
    with pytest.raises(SchemaError) as caught:
        decode(small + b" " * (cap - len(small) + 1), Tracks)
    assert caught.value.field == ""
    assert f"payload of {cap + 1} bytes is over the {cap} bytes" in caught.value.reason


def test_a_million_forged_tracks_are_refused_unparsed() -> None:
    track = encode(Tracks(header=Header(), tracks=[_track(1)]))
    item = track[track.index(b"[") + 1 : track.rindex(b"]")]
    forged = b'{"header":{},"tracks":[' + b",".join([item] * 1_000_000) + b"]}"
    started = time.perf_counter()
    with pytest.raises(SchemaError) as caught:
        decode(forged, Tracks)
    took = time.perf_counter() - started
    # msgspec would say "Expected `array` of length <= 256" after parsing ~150 MB.
    assert caught.value.reason.startswith(f"payload of {len(forged)} bytes")
    assert took < 0.05 * LOADED, took


def test_a_field_without_a_bound_has_no_cap_and_says_which() -> None:
    class Loose(Message):
        header: Header
        items: list[int]

    with pytest.raises(TypeError, match=r"Loose\.items has no max_length"):
        Decoder(Loose)


# --- docs/DESIGN.md's table ------------------------------------------------------------------


def schema_bounds() -> dict[tuple[str, str], int]:
    """(struct, field) -> bound of every array, mapping and string of every struct that
    travels, in the table's spelling: `x[]` an item, `x{}` a key, `x[...]` a value."""
    found: dict[tuple[str, str], int] = {}
    todo = [mi.type_info(t) for t in TYPES]
    done: set[type] = set()
    while todo:
        struct = todo.pop()
        if struct.cls in done:
            continue
        done.add(struct.cls)
        for f in struct.fields:
            for name, bound in _bounded(f.type, f.name, todo):
                found[(struct.cls.__name__, name)] = bound
    return found


def _bounded(info: mi.Type, name: str, todo: list[mi.StructType]) -> Iterator[tuple[str, int]]:
    if isinstance(info, mi.UnionType):
        for member in info.types:
            yield from _bounded(member, name, todo)
    elif isinstance(info, mi.StructType):
        todo.append(info)
    elif isinstance(info, mi.StrType):
        yield name, info.max_length
    elif isinstance(info, mi.ListType):
        yield name, info.max_length
        yield from _bounded(info.item_type, f"{name}[]", todo)
    elif isinstance(info, mi.DictType):
        yield name, info.max_length
        yield from _bounded(info.key_type, f"{name}{{}}", todo)
        yield from _bounded(info.value_type, f"{name}[...]", todo)


def design_bounds() -> dict[tuple[str, str], int]:
    section = DESIGN_MD.read_text().split("### Message bounds", 1)[1].split("\n#", 1)[0]
    table: dict[tuple[str, str], int] = {}
    for struct, fields, bound in re.findall(
        r"^\| (\w+) \| ((?:`[^`]+`(?:, )?)+) \| (\d+) \| [^|]+ \|$", section, flags=re.M
    ):
        for name in re.findall(r"`([^`]+)`", fields):
            assert (struct, name) not in table, f"{struct}.{name} twice in DESIGN.md"
            table[(struct, name)] = int(bound)
    return table


def test_design_md_tables_every_bound_of_the_schemas() -> None:
    schema, design = schema_bounds(), design_bounds()
    assert ("Tracks", "tracks") in schema and ("Detection", "appearance") in schema
    missing = {k: v for k, v in schema.items() if design.get(k) != v}
    extra = sorted(set(design) - set(schema))
    assert not missing, f"DESIGN.md lacks or misstates: {missing}"
    assert not extra, f"DESIGN.md names fields the schemas do not bound: {extra}"


# --- telesocial top's REJ --------------------------------------------------------------------


def _top_with(rejected: dict[str, int | None]) -> str:
    model = TopModel("r", clock=lambda: 10.0)
    for service, count in rejected.items():
        model.on_alive(service, f"pc:{len(service)}", True)
        stats: dict[str, Any] = {"instance": f"pc:{len(service)}", "pid": len(service)}
        if count is not None:
            stats["rejected"] = count
            model.on_node_stats(service, stats)
    snap = model.snapshot()
    assert {s: snap["services"][s]["rejected"] for s in rejected} == rejected
    json.dumps(snap)  # what `top --json` prints
    return render_top(snap, width=80)


def test_top_shows_each_services_rejections_in_a_rej_column() -> None:
    text = _top_with({"safety": 12, "policy": 0, "sim": None})
    lines = text.splitlines()
    header = next(line for line in lines if line.lstrip().startswith("SERVICE "))
    end = header.index("REJ") + len("REJ")  # right-aligned under its name
    cells = {line.split()[0]: line[:end].split()[-1] for line in lines if " alive " in line}
    assert cells == {"safety": "12", "policy": "0", "sim": "-"}  # "-": no stats yet
    assert "REJ = messages it refused" in text
    assert all(len(line) <= 80 for line in lines)


# --- live: a forged message to the real safety service ---------------------------------------


def _track(i: int) -> Track:
    return Track(
        id=i, rho=2.0, phi=0.0, rho_dot=0.0, phi_dot=0.0, x=2.0, y=0.0,
        vx=0.0, vy=0.0, confidence=0.9, age=1.0,
    )  # fmt: skip


def _stats(node: Node, service: str) -> dict[str, Any] | None:
    replies = node.query(f"node/{service}/stats", timeout=1.0)
    return next((r.data for r in replies if r.ok), None)


def _tracks_stats(node: Node) -> dict[str, int]:
    stats = _stats(node, "safety") or {}
    return stats.get("subscriptions", {}).get("perception/tracks", {})


def _put(raw: zenoh.Session, key: str, payload: bytes) -> None:
    # Blocking, not zenoh's default drop when congested: every forged put must arrive.
    raw.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def _put_until_handled(raw: zenoh.Session, key: str, payload: bytes, node: Node) -> bool:
    """One good put, then whether the service has handled one (its route is up)."""
    _put(raw, key, payload)
    time.sleep(0.05)
    return bool(_tracks_stats(node).get("handled", 0))


@pytest.mark.timeout(120)
def test_forged_oversized_tracks_are_counted_by_the_safety_service_which_runs_on(
    router: str, tmp_path: Path
) -> None:
    robot = "boundsbot"
    log = (tmp_path / "safety.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.safety", "--connect", router, "--robot", robot],
        stdout=log,
        stderr=subprocess.STDOUT,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    args = ZenohArgs(mode="client", connect=[router], robot=robot)
    raw = zenoh.open(args.zenoh_config())
    try:
        with Node("forger", args, handle_signals=False, announce=False, open_timeout=10) as node:
            assert wait_for(lambda: _stats(node, "safety") is not None, timeout=30 * LOADED)
            key = f"{robot}/perception/tracks"
            good = encode(Tracks(header=Header(), tracks=[_track(1)]))
            # Until the service's subscription is routed, a put may go nowhere.
            assert wait_for(lambda: _put_until_handled(raw, key, good, node), 10 * LOADED)
            before = _stats(node, "safety")
            assert before is not None
            tracks = [_track(i) for i in range(MAX_TRACKS + 1)]
            one_too_many = encode(Tracks(header=Header(), tracks=tracks), check=False)
            _put(raw, key, one_too_many)  # past the array's bound
            _put(raw, key, one_too_many + b" " * max_payload(Tracks))  # past the payload cap
            rejected = before["subscriptions"]["perception/tracks"]["rejected"]
            assert wait_for(
                lambda: _tracks_stats(node).get("rejected") == rejected + 2, 10 * LOADED
            ), _tracks_stats(node)
            handled = _tracks_stats(node)["handled"]
            _put(raw, key, good)  # and it still takes good ones
            assert wait_for(lambda: _tracks_stats(node).get("handled", 0) > handled, 10 * LOADED)
            after = _stats(node, "safety")
            assert after is not None and proc.poll() is None
            assert after["rejected"] >= before["rejected"] + 2
            # What `telesocial top` (and its --json) shows for it.
            model = TopModel(robot)
            model.on_alive("safety", after["instance"], True)
            model.on_node_stats("safety", after)
            assert model.snapshot()["services"]["safety"]["rejected"] == after["rejected"]
    finally:
        raw.close()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        finally:
            log.close()
    text = (tmp_path / "safety.log").read_text()
    assert "Traceback" not in text
    assert "length <= 256" in text and "payload of" in text  # logged, naming the bound


def test_a_nodes_rejected_total_sums_its_subscriptions_and_its_own_rejections(
    zargs: ZenohArgs,
) -> None:
    """`rejected` in a node's stats (top's REJ): what its typed subscriptions refused,
    plus what a service that decodes raw samples counted as `rejected_<what>`."""
    with Node("counter", zargs, handle_signals=False, open_timeout=5.0) as node:
        sub = node.subscribe("perception/tracks", lambda _tracks: None)
        raw = zenoh.open(zargs.zenoh_config())
        try:
            tracks = [_track(i) for i in range(MAX_TRACKS + 1)]
            forged = encode(Tracks(header=Header(), tracks=tracks), check=False)
            key = node.key("perception/tracks")
            assert wait_for(lambda: _put(raw, key, forged) or sub.rejected, 10 * LOADED)
        finally:
            raw.close()
        node.count("rejected_foreign", 3)
        node.count("dropped_laser", 5)  # a drop is not a rejection
        stats = node.stats()
    subs = stats["subscriptions"]
    assert stats["rejected"] == subs["perception/tracks"]["rejected"] + 3
    assert subs["perception/tracks"]["rejected"] >= 1
