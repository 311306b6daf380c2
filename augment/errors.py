"""The one base class of every user-facing failure.

Anything a user can cause (a bad configuration, a missing or broken input file, a locked or
unwritable output folder, a full disk) raises a subclass of :class:`OvaugError`. The command
line turns these into one line (``Error: <file>: <cause>``) and a non-zero exit; fault-tolerant
mode logs exactly these per item and skips the item. Anything else is a programming error and
is never swallowed as bad input.

Subclasses keep their historical builtin base (``ValueError``, ``RuntimeError``, ``KeyError``)
as a second base, so ``except ValueError`` in callers keeps working.
"""

from __future__ import annotations

import errno
import os


class OvaugError(Exception):
    """A failure the user can fix; ``str(err)`` names the file (or key) and the cause."""


class OutputError(OvaugError, OSError):
    """An output (folder or file) that cannot be written: permissions, a full disk, a read-only
    file system, or an existing output made from other inputs."""

    def __str__(self) -> str:  # OSError's own prints "[Errno N] None: <file>" once errno is set
        return str(self.args[0]) if self.args else ""


class OutputExistsError(OvaugError):
    """An existing output was made from other inputs; it is kept unless ``--force`` is given."""


def os_error_message(err: OSError, path: object | None = None, doing: str = "write") -> str:
    """One line for an ``OSError``: the file, the cause and what to do about it.

    >>> os_error_message(PermissionError(13, "Permission denied", "/x/y"))
    '/x/y: cannot write (permission denied); make the folder writable or choose another output'
    """
    where = path if path is not None else (err.filename or "")
    code = err.errno
    if code in (errno.EACCES, errno.EPERM):
        cause, todo = "permission denied", "make the folder writable or choose another output"
    elif code == errno.ENOSPC:
        cause, todo = "no space left on the device", "free some space or choose another output"
    elif code == errno.EROFS:
        cause, todo = "read-only file system", "choose an output on a writable file system"
    elif code == errno.EDQUOT:
        cause, todo = "disk quota exceeded", "free some space or choose another output"
    else:
        cause, todo = (err.strerror or str(err)).lower(), "check the path"
    return f"{where}: cannot {doing} ({cause}); {todo}"


def output_error(err: OSError, path: object | None = None, doing: str = "write") -> OutputError:
    """An :class:`OutputError` for ``err`` (keeps ``errno`` so callers can still test it)."""
    e = OutputError(os_error_message(err, path, doing))
    e.errno = err.errno
    e.filename = os.fspath(path) if path is not None else err.filename
    return e


class StageError(OvaugError, RuntimeError):
    """A stage cannot go on; the message says which input and why (no traceback for users)."""


class SofaError(OvaugError, ValueError):
    """A SOFA file (or an HRIR set from one) cannot be used; the message names file and cause."""


class LabelError(OvaugError, ValueError):
    """Labels that cannot be produced or used; the message names the utterance and cause."""
