"""Where a command writes its results, checked before anything runs and written so that a failure
is one line naming the file, never a traceback or a lost run (issue 17).

Every output option of every subcommand (`--json`, `--record`, `--plots`, `--plot`, `--out`,
`--log-dir`, `--signing-state`) goes through here:

- `check_output_file(path, flag)` / `check_output_dir(path, flag)`: before anything connects,
  flies or computes, a `UserError` (exit 2) for what is knowable up front: a directory given as a
  file, a file (or a FIFO, a device such as /dev/full) where a directory or a regular file is
  expected, a path below a regular file, a name with a control character (a newline would split
  the one-line messages), an existing ancestor where nothing can be written (tried with a probe
  file: a read-only file system shows only then, and root ignores permission bits), an output
  that is one of the command's inputs;
- `atomic_path(path)` / `write_atomic(path, data)` / `save_figure(fig, path)`: written to a
  temporary file beside the target, then renamed over it, so that a write that fails (ENOSPC,
  EIO, EFBIG) leaves the previous file or none, never half of one;
- `Outputs`: a command's writes after its work is done. Each is tried; one that fails is kept as
  one line (the flag, the file, why) and the others are still written; `Outputs.check()` then
  raises `UserError` with those lines joined, exit `WRITE_FAILED` (7).

This is `offboard`, not `offboard_cli`: the writers of `offboard` (flight_log, plots) and of
`sim` (the campaign's outputs) use it too, and neither may import the command line.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import stat
import unicodedata
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TypeVar

from offboard.command.errors import UserError

WRITE_FAILED = 7  # the exit code of a command whose work was done but an output could not be written

T = TypeVar("T")
_TMP_NUMBERS = itertools.count()  # temporary files of one process, each its own name


def shown(path: str | os.PathLike) -> str:
    """`path` as one printable line: control characters and undecodable bytes (a name that is not
    UTF-8, surrogate-escaped by Python) written as escapes."""
    text = os.fsencode(path).decode("utf-8", "backslashreplace")
    return "".join(c if c.isprintable() or c == " " else c.encode("unicode_escape").decode("ascii") for c in text)


def os_reason(exc: OSError) -> str:
    """An OSError's reason in words, lower case ("no space left on device")."""
    return exc.strerror.lower() if exc.strerror else str(exc)


def _name_problem(text: str) -> str:
    if not text:
        return "an empty path"
    bad = next((c for c in text if unicodedata.category(c) == "Cc"), None)
    if bad is not None:
        return f"the name has a control character (U+{ord(bad):04X}); give a plain file name"
    return ""


def unwritable_dir(directory: Path) -> str:
    """Why no file can be written in `directory` ("" when one can): by trying (a read-only file
    system or a full disk shows only then; permission bits do not bind root)."""
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as exc:
        return f"cannot write there: {exc.strerror or exc}"
    return ""


def _mode(path: Path) -> int | None:
    """The st_mode of what is at `path` (links followed), None when nothing is (or it cannot be
    looked at: a name too long, a loop of links; the checks below then say why)."""
    try:
        return os.stat(path).st_mode
    except (OSError, ValueError):
        return None


def _nearest_existing(path: Path) -> Path:
    ancestor = path
    while _mode(ancestor) is None and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    return ancestor


def _same_as_an_input(path: Path, inputs: Iterable[str | os.PathLike | None]) -> str:
    for given in inputs:
        if given is None:
            continue
        try:
            if os.path.samefile(path, given):
                return f"is an input of this command ({shown(given)}): give another file"
        except (OSError, ValueError):
            continue
    return ""


def file_problem(path: str | os.PathLike, inputs: Iterable[str | os.PathLike | None] = ()) -> str:
    """Why `path` cannot be written as a regular file later ("" when it can): see the module's
    docstring. The missing directories above it are made when it is written."""
    text = os.fspath(path)
    problem = _name_problem(text)
    if problem:
        return problem
    p = Path(text)
    ancestor = _nearest_existing(p)
    mode = _mode(ancestor)
    if ancestor == p and mode is not None:  # it is there: rewritten if it is a regular file
        if stat.S_ISDIR(mode):
            return "is a directory (give a file name)"
        if not stat.S_ISREG(mode):
            return "exists and is not a regular file"
        return _same_as_an_input(p, inputs) or unwritable_dir(p.parent)
    if mode is None or not stat.S_ISDIR(mode):
        return f"{shown(ancestor)} is not a directory"
    return _too_long(p, ancestor) or unwritable_dir(ancestor)


def _too_long(path: Path, ancestor: Path) -> str:
    """A name below `ancestor` longer than its file system takes ("" when none is)."""
    try:
        most = os.pathconf(ancestor, "PC_NAME_MAX")
    except (OSError, ValueError):
        most = 255
    for part in path.absolute().parts[len(ancestor.absolute().parts) :]:
        if len(os.fsencode(part)) > most:
            return f"a name in it is longer than the {most} bytes the file system takes"
    return ""


def check_output_file(
    path: str | os.PathLike | None, flag: str, inputs: Iterable[str | os.PathLike | None] = ()
) -> Path | None:
    """`path` as a Path, or a UserError (exit 2) naming `flag` when it cannot be written later;
    None stays None (the option was not given). `inputs`: the command's input files, which an
    output must not overwrite."""
    if path is None:
        return None
    problem = file_problem(path, inputs)
    if problem:
        raise UserError(f"{flag} {shown(path)}: {problem}")
    return Path(path)


def dir_problem(path: str | os.PathLike, create: bool = False) -> str:
    """Why no file can be written in the directory `path` ("" when one can): see
    `check_output_dir`."""
    text = os.fspath(path)
    problem = _name_problem(text)
    if problem:
        return problem
    p = Path(text)
    ancestor = _nearest_existing(p)
    mode = _mode(ancestor)
    if ancestor == p and mode is not None:
        return unwritable_dir(p) if stat.S_ISDIR(mode) else "exists and is not a directory"
    if mode is None or not stat.S_ISDIR(mode):
        return f"cannot create it: {shown(ancestor)} is not a directory"
    problem = _too_long(p, ancestor)
    if problem or not create:
        return problem or unwritable_dir(ancestor)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"cannot create it: {exc.strerror or exc}"
    return unwritable_dir(p)


def check_output_dir(path: str | os.PathLike | None, flag: str, create: bool = False) -> Path | None:
    """`path` as a Path, or a UserError (exit 2) naming `flag` when no file can be written in it:
    it is not a directory, its nearest existing ancestor is not one, a name in it is too long, or
    nothing can be written there. create: make it now (a flight's log directory, written as it
    flies); otherwise it is made when written."""
    if path is None:
        return None
    problem = dir_problem(path, create)
    if problem:
        raise UserError(f"{flag} {shown(path)}: {problem}")
    return Path(path)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside `path` (the same suffix, so that a writer that picks its format by
    the name picks the same) to write to; renamed over `path` when the block ends without an
    exception, removed otherwise. A symbolic link is written through (its target replaced). The
    missing directories above `path` are made. An OSError names `path`, not the temporary file."""
    target = Path(os.path.realpath(path))
    suffix = target.suffix if len(target.suffix) <= 16 else ""
    tmp = target.with_name(f".tmp-{os.getpid()}-{next(_TMP_NUMBERS)}{suffix}")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        os.replace(tmp, target)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OSError(exc.errno, exc.strerror or str(exc), os.fspath(path)) from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_atomic(path: str | os.PathLike, data: str | bytes) -> Path:
    """`data` (text as UTF-8) into `path` by `atomic_path`; returns the path."""
    raw = data.encode("utf-8", "backslashreplace") if isinstance(data, str) else data
    with atomic_path(path) as tmp, open(tmp, "xb") as fh:
        fh.write(raw)
    return Path(path)


def save_figure(fig, path: str | os.PathLike, dpi: int) -> Path:
    """A matplotlib figure as a PNG by `atomic_path`; the figure is closed whatever happens."""
    import matplotlib.pyplot as plt

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return Path(path)


class Outputs:
    """A command's writes once its work is done: each tried, each failure kept as one line (the
    option, the file, why) while the others are still written; `check()` raises them as one
    UserError, exit WRITE_FAILED."""

    def __init__(self) -> None:
        self.failed: list[str] = []

    def attempt(self, flag: str, path: str | os.PathLike, write: Callable[..., T], *args: object) -> T | None:
        """write(*args) (its result), or None when it raised an OSError (kept for `check`)."""
        try:
            return write(*args)
        except OSError as exc:
            self.lost(flag, exc.filename if exc.filename else path, os_reason(exc))
            return None

    def lost(self, flag: str, path: str | os.PathLike, reason: str) -> None:
        """A file that was not written (a writer that reports rather than raises)."""
        self.failed.append(f"{flag + ' ' if flag else ''}{shown(path)}: {reason}")

    def check(self, done: str = "", what: str = "not written") -> None:
        """UserError(exit WRITE_FAILED) naming every file not written (nothing when all were);
        `done` says what was done all the same ("the table is above")."""
        if self.failed:
            head = f"{done}; but {what}" if done else what
            raise UserError(f"{head}: {'; '.join(self.failed)}", WRITE_FAILED)
