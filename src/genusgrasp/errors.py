"""The one exception for bad input.

Every mistake a user can make (a missing or broken mesh, a malformed hand, a grasp file
from another hand, a setting out of range) raises :class:`UserError`, or one of its
subclasses (``objects.ObjectError``, ``hands.HandError``, ``grasps.GraspFileError``,
``cspace.CSpaceError``), with a message that says what is wrong and what to do. The
command line prints it as one line and exits with status 2. Any other exception is a bug
in genusgrasp and keeps its traceback.

``UserError`` is a ``ValueError``, so code that caught ``ValueError`` still works.
"""

from __future__ import annotations

__all__ = ["UserError"]


class UserError(ValueError):
    """Bad input: the message says what is wrong and what to do."""
