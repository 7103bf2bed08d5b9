"""The exception types that the CLI turns into a single error line and exit code 2, and the
check of an output folder that raises one."""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """Bad input from the user: the message names the bad value and the valid choices."""


class WriteError(OSError):
    """A write into a results or output folder failed (unwritable, read-only, full): the
    message names the file and the reason. The CLI reports it in one line, like a UserError."""

    def __str__(self) -> str:
        return self.strerror or super().__str__()


def check_folder(flag: str, path: str | Path, file_suffixes: tuple[str, ...] = ()) -> None:
    """Raises a UserError when `path` cannot be a folder to write into: when it is an existing
    file or, for commands that name their own files, when it does not exist and ends in one
    of `file_suffixes`."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path}: is a file; {flag} takes a folder to write into")
    if not path.exists() and path.suffix.lower() in file_suffixes:
        raise UserError(
            f"{flag} {path}: names a file, but {flag} takes a folder (the command names "
            f"its files); give a folder such as {path.with_suffix('')}"
        )
