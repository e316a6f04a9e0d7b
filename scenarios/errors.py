"""Errors that the command line reports as one line with exit status 2."""
from __future__ import annotations

import unicodedata


class UsageError(Exception):
    """A user mistake (bad file, key, value or argument): one line, exit 2, no traceback.

    The message names what the user wrote (a key, a value, a path), which may hold any character
    (TOML keys may be quoted, file names may hold newlines): control characters are shown escaped
    (``\\n``, ``\\x00``), so the message stays one line whatever went into it."""

    def __init__(self, message: str):
        super().__init__(one_line(str(message)))


def one_line(text: str) -> str:
    """``text`` with every control character (Unicode category Cc, and the line and paragraph
    separators) escaped as Python writes it in a string literal."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] if unicodedata.category(c) == "Cc"
                   else f"\\u{ord(c):04x}" if ord(c) <= 0xFFFF else f"\\U{ord(c):08x}" for c in text)
