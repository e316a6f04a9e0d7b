"""Errors that the command line reports as one line with exit status 2."""
from __future__ import annotations


class UsageError(Exception):
    """A user mistake (bad file, key, value or argument): one line, exit 2, no traceback."""
