"""The one root of user-facing errors, and the errors of the safety rules (docs/benchmark.md).

Every mistake a user can make (a bad option, file, dataset, parameter, output folder) raises a
subclass of :class:`HirlbenchError` whose ``str()`` is one readable sentence; ``hirlbench``'s
``main()`` prints it on stderr and exits with code 2. Anything else is a bug and keeps its
traceback. The dataset, evaluation, registry and plugin errors all derive from it.
"""

from __future__ import annotations


class HirlbenchError(Exception):
    """A user-facing problem: ``str(error)`` is one sentence; the command line exits with code 2."""

    def __str__(self) -> str:  # subclasses of LookupError would quote the message
        return str(self.args[0]) if self.args else self.__class__.__name__


class ParamsError(HirlbenchError, ValueError):
    """A teacher's or learner's parameter has an unknown name, a wrong type or an out-of-range value."""


class OutputFolderError(HirlbenchError):
    """The output folder cannot be used: not a folder, not writable, holds foreign files, locked."""


class RecordConflictError(HirlbenchError):
    """Two different records share one key: merging them would lose one, so nothing is merged."""


class PluginError(HirlbenchError):
    """A plugin's code failed at run time (raised, answered wrongly, took too long).

    ``plugin`` and ``item`` name the plugin and the teacher (or learner) it registered;
    ``reason`` is what went wrong, in a few words.
    """

    def __init__(self, plugin: str, item: str, reason: str, kind: str = "teacher"):
        self.plugin, self.item, self.reason, self.kind = plugin, item, reason, kind
        super().__init__(f"{kind} {item!r} of plugin {plugin!r} failed: {reason}")

    def __reduce__(self):  # crosses process boundaries (workers) intact
        return (type(self), (self.plugin, self.item, self.reason, self.kind))


class SchedulerError(HirlbenchError):
    """A Dask scheduler address that is malformed or does not answer."""


#: errno names of faults of the machine (space, quota, size limit, device), not of the request: exit code 1
FAULT_ERRNOS = frozenset({"ENOSPC", "EDQUOT", "EFBIG", "EIO", "ENOMEM", "EMFILE", "ENFILE", "EROFS"})


def os_error_sentence(exc: OSError, command: str = "") -> tuple[str, int]:
    """(one sentence, exit code) for an ``OSError`` that reached the command line.

    A fault of the machine (disk full, quota, file-size limit, I/O error: :data:`FAULT_ERRNOS`)
    exits 1 and says how to continue (``run``: ``--resume``); anything else (a missing folder, a
    permission, a name that is taken) is a mistaken path: exit 2, like every other mistake.
    Writes are atomic (temp file + rename), so either way nothing was left half-written.
    """
    import errno as errno_mod
    import os

    name = errno_mod.errorcode.get(exc.errno or 0, "")
    what = exc.strerror or type(exc).__name__
    path = exc.filename if exc.filename is not None else None
    where = f" {os.fsdecode(path)!r}" if path is not None else ""
    if name in FAULT_ERRNOS:
        then = ("free space (or raise the limit) and rerun with --resume to continue from the finished records"
                if command == "run" else "free space (or raise the limit) and run the command again")
        return f"cannot write{where}: {what} ({name}); nothing was left half-written — {then}", 1
    second = f" and {os.fsdecode(exc.filename2)!r}" if getattr(exc, "filename2", None) else ""
    return f"cannot use{where}{second}: {what}" + (f" ({name})" if name else "") + "; check the path and its permissions", 2
