"""Hypothesis strategies for the wire protocol: any message of any type, with any field values
its wire types can hold."""

from __future__ import annotations

from dataclasses import fields

from hypothesis import strategies as st

from harvestd.drivers import wire

_RANGES = {
    "B": (0, 0xFF),
    "H": (0, 0xFFFF),
    "h": (-0x8000, 0x7FFF),
    "I": (0, 0xFFFFFFFF),
    "i": (-0x80000000, 0x7FFFFFFF),
}


def _message_strategy(cls: type[wire.Message]) -> st.SearchStrategy[wire.Message]:
    codes = cls.FORMAT.lstrip("<")
    values = [st.integers(*_RANGES[code]) for code in codes]
    assert len(values) == len(fields(cls)), cls.NAME
    return st.tuples(*values).map(lambda args: cls(*args))


MESSAGES = st.sampled_from(sorted(wire.MESSAGES.values(), key=lambda c: c.TYPE)).flatmap(
    _message_strategy
)
SEQS = st.integers(0, 255)
