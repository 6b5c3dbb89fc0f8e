"""Writing result files without losing data.

Every file the package writes for a user (profiles, PSO checkpoints, JSON results) goes
through :func:`write_atomic`: the bytes go to a temporary file beside the target, which is
then renamed over it, so an interrupted or failed write leaves the old file whole and no
temporary file behind. :func:`check_output_path` says up front (before a long design or
Monte Carlo campaign) whether a path can be written at all.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from .errors import AuvExciteError

__all__ = [
    "OutputPathError",
    "check_json_destination",
    "check_output_path",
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
