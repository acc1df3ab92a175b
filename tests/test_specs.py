import pytest

from ajcli.specs import SpecError, parse_spec


@pytest.mark.parametrize("text, unit, expected", [
    ("0:60:20", "ms", [0.0, 0.02, 0.04, 0.06]),
    ("0:100:5", "ms", [i * 0.005 for i in range(21)]),
    ("5,10ms,0.02s", "ms", [0.005, 0.01, 0.02]),
    ("0ms:10ms:5ms", "ms", [0.0, 0.005, 0.01]),
    ("12", "ms", [0.012]),
    ("30,300", None, [30.0, 300.0]),
    ("10:30:10", None, [10.0, 20.0, 30.0]),
    ("0:0.3:0.1", None, [0.0, 0.1, 0.2, 0.3]),
])
def test_valid_specs(text, unit, expected):
    assert parse_spec(text, unit) == pytest.approx(expected)


@pytest.mark.parametrize("text, words", [
    ("", "empty"), ("1:2", "start:stop:step"), ("0:10:0", "step must be positive"),
    ("10:0:1", "stop is below start"), ("a,b", "not a number"), ("-5", "non-negative"),
    ("1:2:3:4", "start:stop:step"), ("nan", "not finite"), ("5m", "not a number"),
])
def test_bad_specs(text, words):
    with pytest.raises(SpecError, match=words):
        parse_spec(text, "ms")


def test_positive_only():
    with pytest.raises(SpecError, match="positive"):
        parse_spec("0,10", None, positive=True)


@pytest.mark.parametrize("text", ["0:1e9:1e-9", "0:100:0.001"])
def test_a_range_of_too_many_values_is_refused_before_it_is_made(text):
    with pytest.raises(SpecError, match="values; at most 10,000"):
        parse_spec(text, "ms")


def test_the_largest_range_accepted():
    assert len(parse_spec("1:10000:1")) == 10_000
