"""The one exception family the CLI turns into a one-line message and a non-zero exit."""

from __future__ import annotations

__all__ = ["InputError", "ModelError", "ProprioterrainError", "first_line"]


class ProprioterrainError(Exception):
    """Base class: every user-facing failure. ``str(err)`` is one line naming the file and the problem."""


class InputError(ProprioterrainError, ValueError):
    """A recording, bag, labels file or option value is unusable."""


class ModelError(ProprioterrainError, ValueError):
    """A model file is corrupt, tampered with, or does not fit the data it is applied to."""


def first_line(err: BaseException) -> str:
    """The first non-empty line of ``err``'s message, or its type name when the message is empty.

    Third-party errors (pyarrow, rosbags, bosdyn, sqlite) often carry multi-line messages; a one-line error names
    the file and then this.
    """
    for line in str(err).splitlines():
        if line.strip():
            return line.strip()
    return type(err).__name__
