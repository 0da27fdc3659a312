"""Checks of the command line's paths, made before any engagement runs.

Every subcommand that writes files checks its output folder first
(:func:`check_output_dir`), so that a mistake costs nothing: an ``--out`` that is an
existing file, a path under a file, a folder that cannot be written (read-only, not ours,
under ``/proc``) or an empty path is a ``ValueError`` naming the option and the path (the
CLI's exit status 2), before the ~15 s feed-forward engagement or a sweep's executor.
Input files are checked by :func:`check_input_file` (a folder, a missing or unreadable
file). Nothing is created by a check: a refused command leaves no folder behind.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from pathlib import Path

__all__ = ["check_input_file", "check_output_dir", "check_sweep_dir"]


def _reason(exc: OSError) -> str:
    """A short, one-line reason of an ``OSError`` (its strerror, else its errno's name)."""
    if exc.strerror:
        return exc.strerror
    name = errno.errorcode.get(exc.errno or 0)
    return name or type(exc).__name__


def _text(path: str | os.PathLike | None, option: str, what: str = "folder") -> Path:
    """``path`` as a :class:`Path`, refusing None and the empty string (which
    :class:`Path` would read as the working directory)."""
    if path is None:
        raise ValueError(f"{option} needs a path")
    raw = os.fspath(path)
    if isinstance(raw, bytes):
        raw = os.fsdecode(raw)
    if not raw.strip():
        raise ValueError(f"{option} must name a {what}, got {raw!r}")
    if "\x00" in raw:
        raise ValueError(f"{option} must not contain a NUL character, got {raw!r}")
    return Path(raw)


def _probe_writable(folder: Path, option: str, target: Path) -> None:
    """Create and remove a temporary entry in ``folder``: the one reliable test (``os.access``
    says yes to root on a read-only file system and under ``/proc``)."""
    try:
        probe = tempfile.mkdtemp(prefix=".clutch-ilc-probe-", dir=folder)
    except OSError as exc:
        where = "" if folder == target else f" ({folder})"
        raise ValueError(f"{option} {target}: cannot write there{where}: {_reason(exc)}"
                         ) from None
    try:
        os.rmdir(probe)
    except OSError:  # pragma: no cover - we made it a moment ago
        pass


def check_output_dir(path: str | os.PathLike | None, option: str = "--out", *,
                     must_exist: bool = False) -> Path:
    """Check that ``path`` can be (or is) a folder this process writes into.

    Parameters
    ----------
    path : str or path-like
        The folder, existing or to be created (with its missing parents).
    option : str
        The option's name for the message, e.g. ``"--out"``.
    must_exist : bool
        Refuse a folder that does not exist yet (``--resume``, ``report --sweep``).

    Returns
    -------
    Path
        ``path`` as given (not resolved).

    Raises
    ------
    ValueError
        One line naming ``option`` and the path: empty, an existing file, under a file,
        missing (with ``must_exist``) or not writable. Nothing is created.
    """
    p = _text(path, option)
    try:
        if p.exists() and not p.is_dir():
            raise ValueError(f"{option} {p} is a file, not a folder")
        if p.is_dir():
            _probe_writable(p, option, p)
            return p
        if must_exist:
            raise ValueError(f"{option} {p}: no such folder")
        # the nearest existing ancestor must be a folder we can write into
        ancestor = p.absolute().parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise ValueError(f"{option} {p}: {ancestor} is a file, not a folder")
        _probe_writable(ancestor, option, p)
    except OSError as exc:  # a path too long, a loop of links, ...
        raise ValueError(f"{option} {p}: {_reason(exc)}") from None
    return p


def check_sweep_dir(path: str | os.PathLike | None, option: str = "--sweep") -> Path:
    """An existing, writable sweep folder (``clutch-ilc report --sweep DIR``).

    Raises
    ------
    ValueError
        As :func:`check_output_dir`; a missing folder is "no sweep results".
    """
    p = _text(path, option)
    if not p.exists() and not p.is_symlink():
        raise ValueError(f"no sweep results in {p} (no such folder, so no sweep.csv)")
    return check_output_dir(p, option, must_exist=True)


def check_input_file(path: str | os.PathLike | None, option: str) -> Path:
    """Check that ``path`` is an existing, readable file (not a folder).

    Raises
    ------
    ValueError
        One line naming ``option`` and the path.
    """
    p = _text(path, option, "file")
    try:
        if p.is_dir():
            raise ValueError(f"{option} {p} is a folder, not a file")
        if not p.exists():
            raise ValueError(f"{option} {p}: no such file")
        mode = p.stat().st_mode
        if stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode):
            raise ValueError(f"{option} {p} is a pipe, not a file")  # open() would wait
        with open(p, "rb"):
            pass
    except OSError as exc:
        raise ValueError(f"{option} {p}: cannot read it: {_reason(exc)}") from None
    return p
