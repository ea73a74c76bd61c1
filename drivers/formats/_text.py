"""What the readers share: a file's text and lines (TRC, TSV, BVH, ASF/AMC), numbers that name their cell, and
saying once what a file's header got wrong (all of them, C3D too)."""

from __future__ import annotations

import codecs
import logging
from pathlib import Path

from livelaban.errors import FormatError

log = logging.getLogger("livelaban.drivers.formats")

_UTF16_BOMS = (codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)


def read_text(path: Path, kind: str) -> str:
    """The text of the `kind` file at `path`: UTF-8 (a BOM dropped), else Windows-1252 (what Windows tools in
    western locales write), else Latin-1; UTF-16 when it starts with a UTF-16 byte-order mark (Excel's "Unicode
    text").

    Raises:
        FormatError: the file is missing, unreadable, empty (or only white space) or binary (NUL bytes).
    """
    where = repr(str(path))
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"no such {kind} file: {where}") from None
    except OSError as exc:
        raise FormatError(f"cannot read {where}: {exc}") from exc
    return decode_text(raw, where, kind)


def decode_text(raw: bytes, where: str, kind: str) -> str:
    """`raw` as text (see `read_text`); `where` names the file in the errors."""
    if raw.startswith(_UTF16_BOMS):
        try:
            raw = raw.decode("utf-16").encode("utf-8")
        except UnicodeDecodeError as exc:
            raise FormatError(f"{where} starts with a UTF-16 byte-order mark but is not UTF-16 ({exc})") from None
    if raw.startswith(codecs.BOM_UTF8):
        raw = raw[len(codecs.BOM_UTF8) :]
    if not raw.strip():
        raise FormatError(f"{where} is empty, not a {kind} file")
    if b"\x00" in raw:
        raise FormatError(f"{where} holds binary data (NUL bytes), not a {kind} text file")
    for encoding in ("utf-8", "cp1252"):
        try:
            return raw.decode(encoding)
        except UnicodeDecodeError:
            pass
    return raw.decode("latin-1")


def split_lines(text: str) -> list[str]:
    """The lines of `text`, ended by CRLF, LF or CR only (`str.splitlines` also ends them at \\x0b, \\x0c, \\x1c-\\x1e,
    U+0085 and U+2028, which a text viewer shows inside a line); a last empty line is not one."""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return lines


def number(text: str, what: str, where: str) -> float:
    """`text` as a float; a `FormatError` that says `where` and `what` the cell is, otherwise."""
    try:
        return float(text)
    except ValueError:
        raise FormatError(f"{where}: {what} is not a number: {text!r}") from None


def whole_number(text: str, what: str, where: str) -> int:
    """`text` as an integer ("12" or "12.0"); a `FormatError` that says `where` and `what` the cell is, otherwise."""
    value = number(text, what, where)
    if not value.is_integer():
        raise FormatError(f"{where}: {what} is not a whole number: {text!r}")
    if abs(value) >= 2**53:
        raise FormatError(f"{where}: {what} is out of range: {text!r}")
    return int(value)


def report(where: str, discrepancies: list[str]) -> None:
    """Say once, as one warning on the ``livelaban.drivers.formats`` logger, what a file's header got wrong."""
    if discrepancies:
        log.warning("%s: %s", where, "; ".join(discrepancies))
