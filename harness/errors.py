"""The one exception type that the CLI turns into a single error line and a non-zero exit,
and the check of an output folder that raises it."""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """Bad input from the user: the message names the bad value and the valid choices."""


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
