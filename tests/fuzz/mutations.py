"""Byte-level mutations of valid inputs, for hypothesis and for seeded batches alike: a bit
flipped, a byte replaced, inserted or deleted, the input cut short, or a span repeated."""

from __future__ import annotations

import random

from hypothesis import strategies as st

OPS = ("flip", "replace", "insert", "delete", "cut", "repeat")

# (op, position as a fraction of the length, a byte value)
Edit = tuple[str, float, int]

EDITS = st.lists(
    st.tuples(st.sampled_from(OPS), st.floats(0.0, 1.0), st.integers(0, 255)),
    min_size=1,
    max_size=4,
)


def random_edits(rng: random.Random, most: int = 4) -> list[Edit]:
    return [
        (rng.choice(OPS), rng.random(), rng.randrange(256)) for _ in range(rng.randint(1, most))
    ]


def apply_edits(data: bytes, edits: list[Edit]) -> bytes:
    out = bytearray(data)
    for op, where, value in edits:
        at = min(int(where * len(out)), max(0, len(out) - 1))
        if op == "flip" and out:
            out[at] ^= 1 << (value % 8)
        elif op == "replace" and out:
            out[at] = value
        elif op == "insert":
            out.insert(at, value)
        elif op == "delete" and out:
            del out[at]
        elif op == "cut":
            del out[at:]
        elif op == "repeat" and out:
            span = out[at : at + 1 + value % 8]
            out[at:at] = span
    return bytes(out)
