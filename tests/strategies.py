"""Hypothesis strategies for every telesocial message type.

Built from the declared types (`msgspec.inspect.type_info`) rather than by hand,
so a field added to `schemas.messages` is covered without touching this file,
and every generated value respects the declared bounds: finite floats within
their Meta range, strings within max_length, Literal choices, Optional, lists
and dicts. A generated message always passes `schemas.codec.validate`.

    from tests.strategies import any_message, message_strategy

    @given(message_strategy(Tracks, header=st.builds(Header, stamp=st.just(1.0))))
    def test_something(msg): ...

`random_message(type, rng)` builds the same kind of value from a seeded
`random.Random`, for fuzzing and benchmarks where hypothesis does not fit.
"""

from __future__ import annotations

import random
from functools import cache
from typing import Any, TypeVar

import msgspec
import msgspec.inspect as mi
from hypothesis import strategies as st

from schemas.messages import (
    MESSAGE_TYPES,
    Detection,
    Header,
    Message,
    PersonTruth,
    Pose,
    Track,
)

S = TypeVar("S", bound=msgspec.Struct)

#: Where a declared int has no bound, stay inside int64 so that any JSON client
#: (not only Python) could read the value.
INT_MIN = -(2**63)
INT_MAX = 2**63 - 1
#: Lists and dicts stay short: examples stay fast and shrink well.
MAX_ITEMS = 4
#: Strings are short, plus sometimes exactly max_length to hit the boundary.
SHORT_TEXT = 16

#: Every struct that travels inside a message, besides the messages themselves.
NESTED_TYPES: tuple[type[msgspec.Struct], ...] = (Header, Detection, Track, Pose, PersonTruth)


def message_strategy(
    struct_type: type[S], **overrides: st.SearchStrategy[Any]
) -> st.SearchStrategy[S]:
    """A valid instance of any msgspec Struct of the schema (message or nested).

    `overrides` replace the strategy of top-level fields by name, e.g.
    `header=st.builds(Header, stamp=st.floats(0, 10))`. Fields that have a
    default are sometimes left out, so defaults are exercised too.
    """
    unknown = set(overrides) - {f.name for f in mi.type_info(struct_type).fields}
    if unknown:
        raise TypeError(f"{struct_type.__name__} has no field(s) {sorted(unknown)}")
    if not overrides:
        return _struct(struct_type)
    return _struct_from_info(mi.type_info(struct_type), overrides)


def any_message() -> st.SearchStrategy[Message]:
    """A valid instance of any wire message type in `MESSAGE_TYPES`."""
    return st.one_of([message_strategy(t) for t in MESSAGE_TYPES.values()])


def strategy_for(info: mi.Type) -> st.SearchStrategy[Any]:
    """A strategy for values of one `msgspec.inspect` type description."""
    if isinstance(info, mi.StructType):
        return _struct(info.cls)
    if isinstance(info, mi.FloatType):
        return _floats(info)
    if isinstance(info, mi.IntType):
        return _ints(info)
    if isinstance(info, mi.StrType):
        return _text(info)
    if isinstance(info, mi.BoolType):
        return st.booleans()
    if isinstance(info, mi.NoneType):
        return st.none()
    if isinstance(info, mi.LiteralType):
        return st.sampled_from(info.values)
    if isinstance(info, mi.UnionType):
        return st.one_of([strategy_for(t) for t in info.types])
    if isinstance(info, mi.ListType):
        return st.lists(
            strategy_for(info.item_type),
            min_size=info.min_length or 0,
            max_size=_cap(info.max_length, MAX_ITEMS),
        )
    if isinstance(info, mi.DictType):
        return st.dictionaries(
            strategy_for(info.key_type),
            strategy_for(info.value_type),
            min_size=info.min_length or 0,
            max_size=_cap(info.max_length, MAX_ITEMS),
        )
    raise NotImplementedError(f"no strategy for {info!r}; extend tests/strategies.py")


@cache
def _struct(struct_type: type[msgspec.Struct]) -> st.SearchStrategy[Any]:
    # Cached per type: building the strategy tree is the slow part.
    return _struct_from_info(mi.type_info(struct_type), {})


def _struct_from_info(
    info: mi.StructType, overrides: dict[str, st.SearchStrategy[Any]]
) -> st.SearchStrategy[Any]:
    required: dict[str, st.SearchStrategy[Any]] = {}
    optional: dict[str, st.SearchStrategy[Any]] = {}
    for field in info.fields:
        overridden = field.name in overrides
        strategy = overrides[field.name] if overridden else strategy_for(field.type)
        if field.required or overridden:
            required[field.name] = strategy
        else:
            optional[field.name] = strategy
    # A struct may check invariants across fields in __post_init__ (a target
    # point needs both x and y): drawings that break one are not valid values.
    return (
        st.fixed_dictionaries(required, optional=optional)
        .map(lambda kw: _build_or_none(info.cls, kw))
        .filter(lambda value: value is not None)
    )


def _build_or_none(cls: type[S], kwargs: dict[str, Any]) -> S | None:
    try:
        return cls(**kwargs)
    except ValueError:
        return None


def _floats(info: mi.FloatType) -> st.SearchStrategy[float]:
    # Unbounded floats are still finite: JSON has no NaN or infinity.
    return st.floats(
        min_value=info.ge if info.ge is not None else info.gt,
        max_value=info.le if info.le is not None else info.lt,
        exclude_min=info.ge is None and info.gt is not None,
        exclude_max=info.le is None and info.lt is not None,
        allow_nan=False,
        allow_infinity=False,
    )


def _ints(info: mi.IntType) -> st.SearchStrategy[int]:
    low = info.ge if info.ge is not None else (info.gt + 1 if info.gt is not None else INT_MIN)
    high = info.le if info.le is not None else (info.lt - 1 if info.lt is not None else INT_MAX)
    return st.integers(min_value=low, max_value=high)


def _text(info: mi.StrType) -> st.SearchStrategy[str]:
    if info.pattern is not None:
        return st.from_regex(info.pattern, fullmatch=True)
    low = info.min_length or 0
    short = st.text(min_size=low, max_size=_cap(info.max_length, max(SHORT_TEXT, low)))
    if info.max_length is None:
        return short
    # Exactly max_length characters, one of them possibly non-ASCII: length is
    # counted in code points, not bytes.
    longest = st.sampled_from("aé€😀").map(lambda c: c * info.max_length)
    return st.one_of(short, longest)


def _cap(limit: int | None, default: int) -> int:
    return default if limit is None else min(limit, default)


def random_message(struct_type: type[S], rng: random.Random) -> S:
    """A valid instance drawn from a seeded `random.Random`, every field set.

    Deterministic for a given seed, so fuzz corpora and benchmarks repeat.
    """
    return _random_value(mi.type_info(struct_type), rng)


def _random_value(info: mi.Type, rng: random.Random) -> Any:
    if isinstance(info, mi.StructType):
        while True:  # redraw until the struct's own cross-field checks pass
            value = _build_or_none(
                info.cls, {f.name: _random_value(f.type, rng) for f in info.fields}
            )
            if value is not None:
                return value
    if isinstance(info, mi.FloatType):
        low = max(info.ge if info.ge is not None else -1e6, -1e6)
        high = min(info.le if info.le is not None else 1e6, 1e6)
        zero = [0.0] if low <= 0.0 <= high else []  # a range away from 0 never holds it
        rounded = min(max(round(rng.uniform(low, high), 2), low), high)
        return rng.choice([low, high, *zero, rng.uniform(low, high), rounded])
    if isinstance(info, mi.IntType):
        low = info.ge if info.ge is not None else -1000
        high = info.le if info.le is not None else low + 100_000
        return rng.randint(low, high)
    if isinstance(info, mi.StrType):
        limit = _cap(info.max_length, SHORT_TEXT)
        return "".join(rng.choice("abcxyz_-/ é€😀") for _ in range(rng.randint(0, limit)))
    if isinstance(info, mi.BoolType):
        return rng.random() < 0.5
    if isinstance(info, mi.NoneType):
        return None
    if isinstance(info, mi.LiteralType):
        return rng.choice(info.values)
    if isinstance(info, mi.UnionType):
        # Prefer a non-None member: a fuzz seed should have something to mutate.
        members = [t for t in info.types if not isinstance(t, mi.NoneType)] or list(info.types)
        return _random_value(rng.choice(members), rng)
    if isinstance(info, mi.ListType):
        return [_random_value(info.item_type, rng) for _ in range(rng.randint(1, 3))]
    if isinstance(info, mi.DictType):
        n = rng.randint(1, 3)
        return {
            _random_value(info.key_type, rng): _random_value(info.value_type, rng) for _ in range(n)
        }
    raise NotImplementedError(f"no random value for {info!r}; extend tests/strategies.py")
