"""The control protocol's parser and framing: any bytes give a request or a typed error."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harvestd.api import (
    REQUEST_NAMES,
    EstopRequest,
    LineFramer,
    Oversized,
    PickRequest,
    StatusRequest,
    encode,
    parse_request,
)
from harvestd.errors import ApiError, ReplyCode


def error_of(line: bytes, max_bytes: int = 4096) -> tuple[ReplyCode, object]:
    parsed = parse_request(line, max_bytes)
    assert isinstance(parsed, tuple), f"{line!r} parsed as {parsed!r}"
    error, request_id = parsed
    return error.code, request_id


def test_valid_requests_of_every_kind() -> None:
    for name in REQUEST_NAMES:
        parsed = parse_request(json.dumps({"request": name}).encode())
        assert not isinstance(parsed, tuple)
        assert parsed.request == name
    pick = parse_request(b'{"request": "pick", "at": [0.9, -0.1, 1], "id": "cli-1"}')
    assert pick == PickRequest(at=(0.9, -0.1, 1.0), id="cli-1")
    assert parse_request(b'{"request":"pick"}') == PickRequest(at=None)
    assert parse_request(b'{"request":"estop","reason":"hand on the tree","id":3}') == (
        EstopRequest(reason="hand on the tree", id=3)
    )
    assert parse_request(b'  {"request":"status"}\r') == StatusRequest()


@pytest.mark.parametrize(
    ("line", "code"),
    [
        (b"pick the red one", ReplyCode.BAD_REQUEST),  # not JSON
        (b"\xff\xfe{}", ReplyCode.BAD_REQUEST),  # not UTF-8
        (b"[1, 2, 3]", ReplyCode.BAD_REQUEST),  # not an object
        (b'"status"', ReplyCode.BAD_REQUEST),
        (b"{}", ReplyCode.BAD_REQUEST),  # no request name
        (b'{"request": 5}', ReplyCode.BAD_REQUEST),
        (b'{"request": "status", "extra": 1}', ReplyCode.BAD_REQUEST),
        (b'{"request": "pick", "at": [1, 2]}', ReplyCode.BAD_REQUEST),
        (b'{"request": "pick", "at": ["0.9", 0, 0]}', ReplyCode.BAD_REQUEST),
        (b'{"request": "pick", "at": [NaN, 0, 0]}', ReplyCode.BAD_REQUEST),
        (b'{"request": "pick", "at": [1e999, 0, 0]}', ReplyCode.BAD_REQUEST),
        (b'{"request": "pick", "at": [11.0, 0, 0]}', ReplyCode.BAD_REQUEST),
        (b'{"request": "status", "id": true}', ReplyCode.BAD_REQUEST),
        (b'{"request": "status", "id": [1]}', ReplyCode.BAD_REQUEST),
        (b"[" * 5000 + b"]" * 5000, ReplyCode.TOO_LARGE),
        (b'{"request": "dance"}', ReplyCode.UNKNOWN_REQUEST),
    ],
)
def test_malformed_requests_get_typed_errors(line: bytes, code: ReplyCode) -> None:
    assert error_of(line)[0] == code


def test_deep_nesting_within_the_size_limit_is_a_bad_request() -> None:
    assert error_of(b"[" * 4000 + b"]" * 4000, max_bytes=10_000)[0] == ReplyCode.BAD_REQUEST


def test_errors_carry_the_request_id_when_it_can_be_read() -> None:
    assert error_of(b'{"request": "dance", "id": 7}') == (ReplyCode.UNKNOWN_REQUEST, 7)
    assert error_of(b'{"request": "pick", "at": 3, "id": "a"}') == (ReplyCode.BAD_REQUEST, "a")
    assert error_of(b'{"request": "pick", "id": true}') == (ReplyCode.BAD_REQUEST, None)
    assert error_of(b"{broken", 4096) == (ReplyCode.BAD_REQUEST, None)


def test_messages_name_the_field() -> None:
    parsed = parse_request(b'{"request": "pick", "at": [0.9, 0, 20]}')
    assert isinstance(parsed, tuple)
    assert parsed[0].message.startswith("at.2: ")
    unknown = parse_request(b'{"request": "dance"}')
    assert isinstance(unknown, tuple)
    assert "unknown request 'dance'" in unknown[0].message


def test_size_limit() -> None:
    ok = b'{"request": "status", "id": "' + b"x" * 30 + b'"}'
    assert not isinstance(parse_request(ok, max_bytes=len(ok)), tuple)
    assert error_of(ok, max_bytes=len(ok) - 1)[0] == ReplyCode.TOO_LARGE


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_give_a_request_or_a_typed_error(data: bytes) -> None:
    parsed = parse_request(data, max_bytes=200)
    if isinstance(parsed, tuple):
        error, _ = parsed
        assert isinstance(error, ApiError)
        assert error.code in set(ReplyCode)
        if len(data) > 200:
            assert error.code == ReplyCode.TOO_LARGE
    else:
        assert parsed.request in REQUEST_NAMES


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=12,
)


@settings(max_examples=200, deadline=None)
@given(
    st.one_of(st.sampled_from(REQUEST_NAMES), json_values),
    st.dictionaries(st.sampled_from(["at", "id", "reason", "x"]), json_values, max_size=3),
)
def test_any_json_object_gives_a_request_or_a_typed_error(name: object, fields: dict) -> None:  # type: ignore[type-arg]
    line = json.dumps({"request": name, **fields}).encode()
    parsed = parse_request(line)
    if isinstance(parsed, tuple):
        assert parsed[0].code in {ReplyCode.BAD_REQUEST, ReplyCode.UNKNOWN_REQUEST}
        if isinstance(name, str) and name not in REQUEST_NAMES:
            assert parsed[0].code == ReplyCode.UNKNOWN_REQUEST
    else:
        assert parsed.request == name


def expected_frames(stream: bytes, max_bytes: int) -> list[bytes | Oversized]:
    """What the framer must yield for complete lines, computed the plain way."""
    *lines, _tail = stream.split(b"\n")
    return [line if len(line) <= max_bytes else Oversized(0) for line in lines]


def _kinds(items: list[bytes | Oversized]) -> list[bytes | None]:
    return [None if isinstance(item, Oversized) else item for item in items]


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.binary(max_size=40).map(lambda b: b.replace(b"\n", b"")), max_size=8),
    st.lists(st.integers(min_value=1, max_value=50), min_size=1, max_size=20),
)
def test_framing_does_not_depend_on_chunking(lines: list[bytes], cuts: list[int]) -> None:
    stream = b"".join(line + b"\n" for line in lines)
    framer = LineFramer(max_bytes=16)
    got: list[bytes | Oversized] = []
    pos, i = 0, 0
    while pos < len(stream):
        size = cuts[i % len(cuts)]
        got += framer.feed(stream[pos : pos + size])
        pos, i = pos + size, i + 1
    assert _kinds(got) == _kinds(expected_frames(stream, 16))
    assert framer.finish() == []


def test_framer_recovers_after_an_oversized_line_and_keeps_an_unterminated_tail() -> None:
    framer = LineFramer(max_bytes=8)
    assert _kinds(framer.feed(b"x" * 20)) == [None]  # reported as soon as it is too long
    assert framer.feed(b"y" * 20) == []  # same line: reported once
    assert framer.feed(b'\n{"a":1}\n{"b"') == [b'{"a":1}']
    assert framer.finish() == [b'{"b"']


def test_encode_writes_one_line_of_strict_json() -> None:
    line = encode({"ok": True, "error_m": float("nan"), "nested": [float("inf"), 1.5]})
    assert line.endswith(b"\n")
    assert line.count(b"\n") == 1
    assert json.loads(line) == {"ok": True, "error_m": None, "nested": [None, 1.5]}
