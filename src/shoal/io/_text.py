"""The text of a file a user hands shoal: UTF-8, with the byte-order mark spreadsheets write accepted.

Every text reader (tables, candidate records, TOML configuration, the first
line of a heartbeat log) decodes through here, so a file saved as "CSV UTF-8"
by a spreadsheet (which starts with the bytes ``EF BB BF``) reads like any
other, and a file in another encoding is one error naming file and line.
"""

from __future__ import annotations

import os

from shoal.errors import LogFormatError

#: the UTF-8 byte-order mark (U+FEFF encoded), which spreadsheets put before the first header
BOM = b"\xef\xbb\xbf"


def decode_utf8(raw: bytes, file: str | None = None, *, first_line: int = 1) -> str:
    """``raw`` as UTF-8 text, a leading byte-order mark dropped.

    Parameters
    ----------
    raw : bytes
        The file's bytes (or one line's, with ``first_line`` its line number).
    file : str, optional
        Path, for the error.
    first_line : int
        1-based line number of the first byte of ``raw``.

    Raises
    ------
    LogFormatError
        A byte sequence that is not UTF-8, naming the file, its line and the
        byte offset within ``raw``.

    >>> decode_utf8(BOM + b"t,id\\n")
    't,id\\n'
    """
    skip = len(BOM) if raw.startswith(BOM) else 0
    try:
        return raw[skip:].decode("utf-8")
    except UnicodeDecodeError as exc:
        at = skip + exc.start
        raise LogFormatError(f"not UTF-8 text ({exc.reason} at byte {at}); save the file as UTF-8",
                             file=file, line=first_line + raw.count(b"\n", 0, at)) from None


def read_utf8(path: str | os.PathLike) -> str:
    """The text of the file at ``path`` (:func:`decode_utf8`); a file that cannot be read is a LogFormatError."""
    fname = os.fspath(path)
    try:
        with open(fname, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise LogFormatError(f"cannot open: {exc.strerror}", file=fname) from None
    return decode_utf8(raw, fname)
