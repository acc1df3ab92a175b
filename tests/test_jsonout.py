"""jsonout.dumps: the text json.dumps(plain(value), indent=2, allow_nan=False) gives, in one pass."""

import enum
import json
from collections import OrderedDict, namedtuple
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ajcli.jsonout import dumps, plain
from ajcli.pipeline import design


def reference(value):
    """What dumps wrote before it encoded in one pass (kept as the reference)."""
    return json.dumps(plain(value), indent=2, allow_nan=False)


class Colour(str, enum.Enum):
    RED = "red"


class Level(enum.IntEnum):
    HIGH = 3


Point = namedtuple("Point", "x y")

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.floats(width=32).map(np.float32), st.floats().map(np.float64),
    st.integers(-2**62, 2**62).map(np.int64), st.booleans().map(np.bool_), st.just(Colour.RED), st.just(Level.HIGH))
keys = st.one_of(st.text(max_size=6), st.integers(-5, 5), st.floats(-2, 2), st.booleans(), st.none())
documents = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.lists(inner, max_size=4).map(tuple),
        st.dictionaries(keys, inner, max_size=4), st.dictionaries(st.text(max_size=4), inner, max_size=3).map(OrderedDict),
        st.lists(st.floats(), max_size=5).map(np.array), st.tuples(inner, inner).map(lambda p: Point(*p)),
        st.lists(st.integers(-9, 9), max_size=6).map(lambda v: np.array(v).reshape(-1, 1))),
    max_leaves=30)


@settings(max_examples=400, deadline=None)
@given(documents)
def test_dumps_is_json_dumps_of_plain(value):
    assert dumps(value) == reference(value)


@pytest.mark.parametrize("value", [{"4": None, 4: 1}, {4: 1, "4": None}, {True: 1, "True": 2, None: 3, "None": 4},
                                   {"a": {0.5: [1], "0.5": [2]}}])
def test_dumps_of_keys_that_plain_makes_one(value):
    """Keys of one text after str() are one key, as in plain(): hypothesis found {'4': None, 4: None} written twice."""
    assert dumps(value) == reference(value)


def test_dumps_of_a_design_is_json_dumps_of_plain(sedan):
    data = design(sedan, gears=(2,), jobs=1).to_dict()
    assert dumps(data) == reference(data) and len(dumps(data)) > 10_000


@pytest.mark.parametrize("value", [Path("x"), {"a": [1, {2, 3}]}, object()])
def test_dumps_refuses_what_json_refuses(value):
    with pytest.raises(TypeError, match="not JSON serializable"):
        reference(value)
    with pytest.raises(TypeError, match="not JSON serializable"):
        dumps(value)
