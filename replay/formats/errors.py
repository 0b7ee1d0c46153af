"""The error every raw-input parser raises, and reading a text file with it."""

from __future__ import annotations

from pathlib import Path


class RawLogError(ValueError):
    """Bad input: the message names the file, the line and the field when they are known."""

    def __init__(
        self, file: str | Path, message: str, line: int | None = None, field: str | None = None
    ) -> None:
        self.file, self.line, self.field, self.reason = str(file), line, field, message
        where = self.file + (f", line {line}" if line is not None else "")
        what = f"field {field!r}: " if field else ""
        super().__init__(f"{where}: {what}{message}")


def read_text(path: Path) -> str:
    """The UTF-8 text of ``path`` (BOM dropped); unreadable files raise :class:`RawLogError`."""
    try:
        return path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise RawLogError(path, f"cannot read file ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise RawLogError(path, f"not UTF-8 text (byte {exc.start})") from exc
