"""Writing result files without losing data.

Every file the package writes for a user (profiles, PSO checkpoints, JSON results) goes
through :func:`write_atomic`: the bytes go to a temporary file beside the target, which is
then renamed over it, so an interrupted or failed write leaves the old file whole and no
temporary file behind. :func:`check_output_path` says up front (before a long design or
Monte Carlo campaign) whether a path can be written at all, and :func:`check_not_input`
that it is none of the command's input files (an output never overwrites an input).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path

from auv_excite.core.errors import AuvExciteError

__all__ = [
    "OutputPathError",
    "check_json_destination",
    "check_not_input",
    "check_output_path",
    "is_file",
    "same_file",
    "table_stream",
    "write_atomic",
    "write_json_result",
]


class OutputPathError(AuvExciteError):
    """An output path that cannot be written (directory, device, missing or read-only folder)."""


def check_output_path(
    path, what: str = "output file", *, create_parent: bool = True, streams: bool = False
) -> Path:
    """Refuse a path the package could not write a result file to, before any work.

    Parameters
    ----------
    path : str or PathLike
        The file to be written.
    what : str
        What the file is, for the message ("profile", "checkpoint", ...).
    create_parent : bool
        Whether a missing parent folder will be created (it must then be creatable).
    streams : bool
        Accept an existing device or pipe (``/dev/stdout``, a process substitution): the
        caller writes into it instead of renaming over it (see :func:`write_json_result`).

    Returns
    -------
    Path
        ``path`` as a Path.

    Raises
    ------
    OutputPathError
        Empty path; an existing directory, device or other non-regular file (renaming over
        it would replace ``/dev/null`` with a regular file); a parent that is not a folder
        or that the user cannot write to.
    """
    if path is None or str(path) == "":
        raise OutputPathError(f"{what}: empty path; give a file name such as out.json")
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {str(path)!r} is a directory; give the path of a file")
    if path.exists() and not path.is_file():
        if streams:
            return path
        raise OutputPathError(
            f"{what} {str(path)!r} is not a regular file (a device or a pipe); give the path "
            "of a file to write"
        )
    parent = path.parent
    while not parent.exists() and create_parent and parent != parent.parent:
        parent = parent.parent  # the first existing ancestor is where folders get made
    if not parent.is_dir():
        raise OutputPathError(
            f"{what} {str(path)!r}: {str(parent)!r} is not a folder"
            if parent.exists()
            else f"{what} {str(path)!r}: folder {str(path.parent)!r} does not exist"
        )
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"{what} {str(path)!r}: folder {str(parent)!r} is not writable")
    return path


def is_file(path) -> bool:
    """Whether ``path`` names an existing regular file; False also for a name the system
    cannot look up (too long, a NUL character, a folder that cannot be searched)."""
    try:
        return Path(path).is_file()
    except (OSError, ValueError):
        return False


def same_file(a, b) -> bool:
    """Whether paths ``a`` and ``b`` name one file: the same device and inode when both
    exist (so also through a symbolic or a hard link), the same real path otherwise."""
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        try:
            return os.path.realpath(a) == os.path.realpath(b)
        except (OSError, ValueError):
            return False


def _is_stream_name(path) -> bool:
    """A name for a process's own streams (``/dev/stdout``, ``/dev/fd/1``, ...): under a
    redirection it names the file the shell opened (and already truncated) for it."""
    p = os.path.abspath(path)
    return p in ("/dev/stdout", "/dev/stderr", "/dev/null") or p.startswith(
        ("/dev/fd/", "/proc/self/fd/")
    )


def check_not_input(output, inputs: Mapping[str, object], what: str = "output file") -> None:
    """Refuse, before any work, an output path that is one of the command's inputs.

    Parameters
    ----------
    output : str, PathLike or None
        The file to be written; None, ``""`` and ``"-"`` (stdout) are never inputs, nor is
        an existing device, pipe or folder (:func:`check_output_path` says whether those
        can be written).
    inputs : mapping of str to path, sequence of paths or None
        What each input is ("profile input", "--warm-start profile") and its file(s);
        None and ``"-"`` are skipped.
    what : str
        What the output is, for the message ("--json", "--rrd review").

    Raises
    ------
    OutputPathError
        If ``output`` is the same file as an input (by :func:`same_file`).
    """
    if output is None or str(output) in ("", "-") or _is_stream_name(output):
        return
    out = Path(output)
    try:
        if out.exists() and not out.is_file():
            return
    except (OSError, ValueError):
        return  # a name the system cannot look up is refused by check_output_path
    for name, paths in inputs.items():
        if paths is None or isinstance(paths, (str, os.PathLike)):
            paths = (paths,)
        for path in paths:
            if path is None or str(path) in ("", "-") or not same_file(out, path):
                continue
            link = os.path.realpath(out) != os.path.realpath(path) or out.is_symlink()
            raise OutputPathError(
                f"{what} {str(output)!r} is the same file as the {name} {str(path)!r}"
                f"{' (a link to it)' if link else ''}; write the result to another file"
            )


def write_atomic(path, data: bytes | str, what: str = "output file") -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    The parent folder is created if missing. On any failure the temporary file is removed
    and an existing ``path`` is left as it was. Text is written as UTF-8.
    """
    # through a symbolic link to the file it names (a rename would replace the link)
    path = check_output_path(Path(os.path.realpath(check_output_path(path, what))), what)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
        if path.exists():  # keep the permissions the user gave the file
            os.chmod(tmp, path.stat().st_mode & 0o7777)
        else:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def table_stream(json_dest):
    """Where a command prints its human table: stderr when ``--json -`` puts the JSON on
    stdout (so that stdout parses as JSON), stdout otherwise."""
    return sys.stderr if json_dest == "-" else sys.stdout


def check_json_destination(dest, what: str = "--json") -> None:
    """Refuse, before the work, a ``--json`` destination :func:`write_json_result` could not
    write (None: no JSON asked for; ``"-"``: stdout)."""
    if dest not in (None, "-"):
        check_output_path(dest, what, streams=True)


def write_json_result(dest, doc, what: str = "JSON result") -> None:
    """``doc`` as indented JSON to stdout (``dest == "-"``), into a device or pipe, or
    atomically to the file ``dest``."""
    text = json.dumps(doc, indent=2) + "\n"
    if dest == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    path = check_output_path(dest, what, streams=True)
    if path.exists() and not path.is_file():  # a device or a pipe: written into, not replaced
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
    else:
        write_atomic(path, text, what)
