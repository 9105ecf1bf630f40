"""Where a plan may be recorded: the one policy for a request's ``bag_dir``.

Bags are written only inside the planner's recording root (its ``bag_dir`` parameter). A request's ``bag_dir``
names a directory inside it, relative to it; it is refused before anything is created when it is absolute outside
the root, starts with ``~``, has a ``..`` component, or leaves the root through a symlink;
``allow_client_bag_dirs`` turns client-chosen directories off. The disk bounds are the bag writer's
(:class:`~incision_planner.bag.writer.BagLimits`). A symlink made inside the root after the check is not seen:
the root must not be writable by the planner's clients.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath

from .bounds import RequestError

__all__ = ["FIELD", "BagDirError", "resolve_bag_dir"]

#: The request field this policy concerns, as every refusal names it.
FIELD = "request.bag_dir"


class BagDirError(RequestError):
    """A request's ``bag_dir`` the policy refuses; ``str()`` starts with ``"request.bag_dir: "``."""

    def __init__(self, reason: str) -> None:
        super().__init__(FIELD, reason)


def resolve_bag_dir(root: str | Path, requested: str, allow_client_dirs: bool) -> Path:
    """The directory a plan's bag goes into: the recording root, or the request's directory inside it.

    Parameters
    ----------
    root : the recording root (the planner's ``bag_dir`` parameter; relative to the working directory, ``~``
        expanded: it is the operator's choice, not the client's).
    requested : the request's ``bag_dir``; ``""`` means the root itself.
    allow_client_dirs : whether a request may name a directory at all.

    Returns
    -------
    Path
        Absolute, symlinks resolved, inside ``root`` (which need not exist yet). Nothing is created.

    Raises
    ------
    BagDirError
        Naming ``request.bag_dir`` and the reason: client directories are off, the name is an absolute path
        outside the root, starts with ``~``, has a ``..`` component or a NUL character, or leaves the root
        through a symlink.
    """
    base = Path(root).expanduser().resolve()
    if not requested:
        return base
    if not allow_client_dirs:
        raise BagDirError(f"{requested!r} refused: client-chosen directories are off (allow_client_bag_dirs: "
                          f"false); leave it empty to record into the planner's recording root")
    if "\0" in requested:
        raise BagDirError("contains a NUL character")
    name = PurePosixPath(requested)
    if requested.startswith("~"):
        raise BagDirError(f"{requested!r} refused: '~' is not expanded; name a directory relative to the "
                          f"recording root")
    if ".." in name.parts:
        raise BagDirError(f"{requested!r} refused: '..' components are not allowed")
    if name.is_absolute():  # allowed only where it names a directory of the root (symlinks followed)
        target = Path(name).resolve()
        if not target.is_relative_to(base):
            raise BagDirError(f"{requested!r} refused: an absolute path outside the recording root; name a "
                              f"directory relative to the root")
        return target
    target = (base / name).resolve()  # follows every symlink that exists along the way
    if not target.is_relative_to(base):
        raise BagDirError(f"{requested!r} refused: leads out of the recording root through a symlink")
    return target
