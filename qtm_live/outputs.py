"""Files a command writes: never one of its inputs, checked before the run, replaced whole.

    with OutputFiles({"--assignments": csv_path, "-o": c3d_path}, inputs={"take": raw}) as out:
        write_csv(out["--assignments"], ...)   # a temporary file beside csv_path
    # here, and only if the block succeeded, every temporary file is renamed over its output

Refused before any work is done, each as one InputFileError naming the file: an output that
is the same file as an input (also through a symlink or a hard link) or as another output, an
output that is a directory or a read-only file, and one whose directory cannot be written.
A failed run removes its temporary files and leaves existing outputs as they were.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from types import TracebackType
from typing import Self

from qtm_live.errors import InputFileError, QtmLiveError

PathLike = str | os.PathLike[str]


def same_file(a: PathLike, b: PathLike) -> bool:
    """True when `a` and `b` name one file: by device and inode when both exist (symlinks,
    hard links, bind mounts), else by their resolved paths."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return Path(a).resolve() == Path(b).resolve()


class OutputFiles:
    """Outputs by flag name (None entries are skipped), checked against `inputs` by name."""

    def __init__(
        self, outputs: dict[str, PathLike | None], *, inputs: dict[str, PathLike | None]
    ) -> None:
        self.outputs = {k: Path(v) for k, v in outputs.items() if v is not None}
        self.inputs = {k: Path(v) for k, v in inputs.items() if v is not None}
        self._temps: dict[str, Path] = {}

    def check(self) -> None:
        """Raise InputFileError for the first output that cannot or must not be written."""
        names = list(self.outputs)
        for i, name in enumerate(names):
            out = self.outputs[name]
            for what, inp in self.inputs.items():
                if same_file(out, inp):
                    raise InputFileError(
                        f"{out}: {name} is the same file as the {what} ({inp}); "
                        "refusing to overwrite an input"
                    )
            for other in names[:i]:
                if same_file(out, self.outputs[other]):
                    raise InputFileError(f"{out}: {other} and {name} name the same file")
            if out.is_dir():
                raise InputFileError(f"{out}: {name} is a directory")
            if out.exists() and not os.access(out, os.W_OK):
                raise InputFileError(f"{out}: {name} is not writable")

    def __enter__(self) -> Self:
        self.check()
        try:
            for name, out in self.outputs.items():
                self._temps[name] = self._create_temp(out)
        except BaseException:
            self._remove_temps()
            raise
        return self

    def __getitem__(self, name: str) -> Path:
        """The temporary path to write `name`'s content to."""
        return self._temps[name]

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            self._remove_temps()
            if isinstance(exc, QtmLiveError):  # name the output, not its temporary file
                text = str(exc)
                for name, temp in self._temps.items():
                    text = text.replace(str(temp), str(self.outputs[name]))
                if text != str(exc):
                    raise type(exc)(text) from None
            return
        try:
            for name, temp in self._temps.items():
                os.replace(temp, self.outputs[name])
        except OSError as err:
            self._remove_temps()
            raise InputFileError(
                f"{self.outputs[name]}: cannot write ({err.strerror or err})"
            ) from None

    @staticmethod
    def _create_temp(out: Path) -> Path:
        # O_EXCL with mode 0o666: a fresh name, and the user's umask applies as for any file
        temp = out.with_name(f".{out.name}.{secrets.token_hex(4)}.tmp")
        try:
            os.close(os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except OSError as err:
            raise InputFileError(f"{out}: cannot write ({err.strerror or err})") from None
        return temp

    def _remove_temps(self) -> None:
        for temp in self._temps.values():
            try:
                temp.unlink()
            except FileNotFoundError:
                pass
