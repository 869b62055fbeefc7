"""The one exception family the CLI turns into a one-line message and a non-zero exit."""

from __future__ import annotations

__all__ = ["InputError", "ModelError", "ProprioterrainError"]


class ProprioterrainError(Exception):
    """Base class: every user-facing failure. ``str(err)`` is one line naming the file and the problem."""


class InputError(ProprioterrainError, ValueError):
    """A recording, bag, labels file or option value is unusable."""


class ModelError(ProprioterrainError, ValueError):
    """A model file is corrupt, tampered with, or does not fit the data it is applied to."""
