"""Structured mutations of real input files, for the readers' fuzz tests (issue 9).

A mutation is what a careless person or a broken tool does to a good file: a line
(key, row) deleted, duplicated or swapped, a field deleted, a number scaled by 1000,
negated or replaced by the wrong type, NaN or inf, an id copied onto another row,
a byte-order mark, CRLF line ends, Latin-1 or stray bytes, truncation.

Every fuzz test asserts the same contract: the reader returns a sane result or
raises dishsurf's ``InputError`` with one line that names the file and the line or
the field; no other exception escapes, and the input file is left as it was.
"""

from __future__ import annotations

import os
import re

from hypothesis import settings
from hypothesis import strategies as st

__all__ = ["PROFILE", "assert_one_line_naming", "mutated", "mutated_text"]

# The suite runs the "ci" profile (tests/conftest.py); HYPOTHESIS_PROFILE=thorough
# runs 1000+ examples per reader.
PROFILE = settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

_NUMBER = re.compile(rb"(?<![\w.])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?![\w.])")
_FIELD = re.compile(rb"[^,;\t ]+")
# What may replace a number: wrong types and signs, non-finite and unit-mistake values.
_REPLACEMENTS = (
    b"nan",
    b"inf",
    b"-inf",
    b"",
    b"abc",
    b"1,5",
    b"1e309",
    b"0",
    b"-0",
    b"1_000",
    b"\xb0",
    b"\x00",
    b"true",
    b'"x"',
    b"[1, 2]",
    b"{}",
    b"12 km",
    b"99999999999999999999",
)
_OPS = (
    "scale",
    "replace",
    "negate",
    "delete_line",
    "duplicate_line",
    "swap_lines",
    "delete_field",
    "copy_first_field",
    "truncate",
    "bom",
    "crlf",
    "latin1",
    "insert_bytes",
)


def _apply(draw, op, data):
    lines = data.split(b"\n")
    if op in ("scale", "replace", "negate"):
        numbers = list(_NUMBER.finditer(data))
        if not numbers:
            return data
        m = numbers[draw(st.integers(0, len(numbers) - 1))]
        token = m.group()
        if op == "scale":
            factor = draw(st.sampled_from((b"e3", b"e-3", b"e6")))
            new = token + factor if b"e" not in token.lower() else token + b"0"
        elif op == "negate":
            new = token[1:] if token.startswith(b"-") else b"-" + token
        else:
            new = draw(st.sampled_from(_REPLACEMENTS))
        return data[: m.start()] + new + data[m.end() :]
    if op in ("delete_line", "duplicate_line", "swap_lines", "delete_field", "copy_first_field"):
        i = draw(st.integers(0, len(lines) - 1))
        j = draw(st.integers(0, len(lines) - 1))
        if op == "delete_line":
            del lines[i]
        elif op == "duplicate_line":
            lines.insert(j, lines[i])
        elif op == "swap_lines":
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "delete_field":
            fields = list(_FIELD.finditer(lines[i]))
            if fields:
                f = fields[draw(st.integers(0, len(fields) - 1))]
                lines[i] = lines[i][: f.start()] + lines[i][f.end() :]
        else:  # an id (or key) copied onto another row: duplicate ids
            a, b = _FIELD.search(lines[i]), _FIELD.search(lines[j])
            if a and b:
                lines[j] = lines[j][: b.start()] + a.group() + lines[j][b.end() :]
        return b"\n".join(lines)
    if op == "truncate":
        return data[: draw(st.integers(0, len(data)))]
    if op == "bom":
        return b"\xef\xbb\xbf" + data
    if op == "crlf":
        return data.replace(b"\n", b"\r\n")
    at = draw(st.integers(0, len(data)))
    if op == "latin1":
        insert = draw(st.sampled_from((b"\xb0", b"\xe9", b"\xb5m", b"\xa0", b"\x85")))
    else:
        insert = draw(st.binary(min_size=1, max_size=4))
    return data[:at] + insert + data[at:]


@st.composite
def mutated(draw, data):
    """``data`` (bytes of a good file) with one to three mutations applied."""
    ops = draw(st.lists(st.sampled_from(_OPS), min_size=1, max_size=3))
    for op in ops:
        data = _apply(draw, op, data)
    return data


@st.composite
def mutated_text(draw, text):
    """A one-line spec (str) mutated like a file, decoded back to text."""
    data = draw(mutated(text.encode()))
    return data.decode("utf-8", errors="surrogateescape" if draw(st.booleans()) else "replace")


_LINE = re.compile(r"\blines? \d+")


def assert_one_line_naming(exc, file, *, fields=(), whole_file=()):
    """The refusal is one line naming ``file`` and a line, a field or a whole-file fault.

    Parameters
    ----------
    exc : BaseException
        The refusal (already checked to be an InputError).
    file : str
        How the message must name the file (or the option, for a spec).
    fields : iterable of str
        Names of fields or keys, any of which counts as naming the place.
    whole_file : iterable of str
        Phrases of faults of the whole file (empty, no data), which have no line.
    """
    message = str(exc)
    assert "\n" not in message and "\r" not in message, message
    assert file in message, (file, message)
    assert (
        _LINE.search(message)
        or any(f in message for f in fields)
        or any(p in message for p in whole_file)
    ), message
