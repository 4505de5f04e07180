"""``pfslam.cli.common.parse_value`` / ``parse_assignments``: the ``--set NAME=VALUE`` parsing that
``pfslam slam grid`` and ``pfslam slam graph-refine`` share."""

import pytest

from pfslam.cli.common import parse_assignments, parse_value


@pytest.mark.parametrize(
    "text, expected",
    [("3", 3), ("-2", -2), ("0.5", 0.5), ("1e-3", 1e-3), ("True", True), ("false", False), ("None", None),
     ("line", "line")],
)
def test_parse_value(text, expected):
    got = parse_value(text)
    assert got == expected and type(got) is type(expected)


def test_parse_assignments_keeps_text_after_first_equals():
    assert parse_assignments(["a=1", "b=x=y", "c=0.25"]) == {"a": 1, "b": "x=y", "c": 0.25}


def test_parse_assignments_rejects_item_without_equals():
    class Bad(Exception):
        pass

    with pytest.raises(Bad, match=r"--set: expected NAME=VALUE, found 'ogain'"):
        parse_assignments(["ogain"], error=Bad)
