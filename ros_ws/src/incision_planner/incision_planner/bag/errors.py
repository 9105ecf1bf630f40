"""Exceptions raised by the bag package."""

from __future__ import annotations

__all__ = ["BagError", "BagLimitError", "CdrError", "TypeNotFoundError", "repair_command"]

#: The command that repairs a torn bag (``bag/recover.py``; it needs no ROS installation).
RECOVER_COMMAND = "python -m incision_planner.bag.recover"


def repair_command(bag: object) -> str:
    """The command line that repairs the torn bag ``bag`` (a directory or its .mcap file), as a user types it."""
    return f"{RECOVER_COMMAND} {bag}"


class BagError(Exception):
    """A bag cannot be created, written, read or repaired.

    The message always names the path involved and the reason, so a caller can report it and carry on.
    """


class BagLimitError(BagError):
    """A bag reached one of its disk bounds (size, free space): nothing more is written, but unlike other write
    errors the bag stays complete, and :meth:`~.writer.BagWriter.close` finishes it as usual."""


class TypeNotFoundError(BagError, LookupError):
    """A message type's definition or Python class cannot be found (ament index / import path)."""


class CdrError(ValueError):
    """A CDR buffer does not match the layout expected for its message type."""
