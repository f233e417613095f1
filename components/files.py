"""Reading files named by the user, and quoting their contents in messages.

Every reader of user-named files (model files, sweep files, pressure CSVs) goes through
:func:`read_bounded`: only a regular file of at most ``limit`` bytes is read, so a FIFO, a device
(``/dev/zero``, ``/dev/urandom``) or a huge file is refused with one line instead of hanging or
filling memory.  Limits (bytes):

=====================  ==========  ===========================================
``MODEL_FILE_LIMIT``   1 MiB       model files (``load_model``, a sweep's model)
``SWEEP_FILE_LIMIT``   4 MiB       sweep files (room for ~10^5 explicit cases)
``CSV_LIMIT``          64 MiB      measured pressure traces (``pressure_csv``), time series
                                   (:func:`read_csv_columns`, ``TimeTable`` from = "csv")
=====================  ==========  ===========================================

Within :func:`recording_reads` every file read is noted with the sha256 of the bytes read, so
that a caller (the sweep's case identity) knows exactly what a model depended on.

:func:`shown` is the one way a value from a file appears in an error message: a bounded,
printable repr (control characters escaped), so a message never echoes a file's contents.
"""
from __future__ import annotations

import contextlib
import contextvars
import hashlib
import math
import os
import reprlib
import stat
from .errors import UserError

__all__ = ["CSV_LIMIT", "FileReadError", "MODEL_FILE_LIMIT", "SWEEP_FILE_LIMIT", "note_read", "read_bounded",
           "read_csv_columns", "recording_reads", "shown", "shown_key"]

MODEL_FILE_LIMIT = 1 << 20
SWEEP_FILE_LIMIT = 4 << 20
CSV_LIMIT = 64 << 20

#: longest repr of a value quoted in a message (characters)
SHOWN_LIMIT = 40


class FileReadError(UserError):
    """A user-named file that is not read: not a regular file, or larger than its limit.
    str() is one line naming the file.  (Failures of open() itself stay OSError.)"""


_reads: contextvars.ContextVar[dict | None] = contextvars.ContextVar("gearrattle_reads", default=None)


@contextlib.contextmanager
def recording_reads():
    """Collect {resolved path: sha256 hex} of every file read by :func:`read_bounded` inside."""
    reads: dict[str, str] = {}
    token = _reads.set(reads)
    try:
        yield reads
    finally:
        _reads.reset(token)


def note_read(path, digest: str) -> None:
    """Count ``path`` as read with the sha256 hex ``digest`` inside :func:`recording_reads` (a
    file the model depends on that is not read through :func:`read_bounded`)."""
    reads = _reads.get()
    if reads is not None:
        reads[os.path.realpath(path)] = digest


def read_bounded(path, limit: int, what: str) -> bytes:
    """The bytes of the regular file ``path`` (at most ``limit`` bytes).

    Opened non-blocking (a FIFO without a writer does not block the open), checked with fstat()
    on the open descriptor (no race with a swapped path), read to at most limit + 1 bytes (a file
    growing meanwhile is still caught).  Raises :class:`FileReadError` naming ``what`` and the
    file, or OSError if it cannot be opened.
    """
    src = os.fspath(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) \
        | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    fd = os.open(src, flags)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) \
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file"
            raise FileReadError(f"{src}: {what} is {kind}; only a regular file is read")
        if st.st_size > limit:
            raise FileReadError(f"{src}: {what} is {st.st_size} bytes, more than the limit of {limit} bytes")
        chunks, n = [], 0
        while n <= limit:
            chunk = os.read(fd, limit + 1 - n)
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
        if n > limit:
            raise FileReadError(f"{src}: {what} grew beyond the limit of {limit} bytes while being read")
    finally:
        os.close(fd)
    data = b"".join(chunks)
    reads = _reads.get()
    if reads is not None:
        reads[os.path.realpath(src)] = hashlib.sha256(data).hexdigest()
    return data


def read_csv_columns(path, columns: dict[str, str], what: str, *, max_rows: int,
                     increasing: str | None = None) -> list[list[float]]:
    """The columns named in the header of the CSV file ``path``, as finite numbers, one list per entry
    of ``columns`` ({the parameter that names it, e.g. "load.column": its header name}).

    The first line that is neither blank nor a comment (``#``) is the header; columns are chosen by
    their header names only, never by position.  Fields are separated by commas, else semicolons,
    else tabs, else white space (whichever the header uses first).  The column of the parameter
    ``increasing`` (e.g. time) must increase strictly from row to row.  Read through
    :func:`read_bounded` (``CSV_LIMIT``); at most ``max_rows`` data rows.  Every problem is one
    :class:`FileReadError` line ``"<path>: [line <n>: ]<problem>"``; OSError if it cannot be opened.
    """
    src = os.fspath(path)
    try:
        lines = read_bounded(src, CSV_LIMIT, what).decode("utf-8-sig").splitlines()
    except UnicodeDecodeError as exc:
        raise FileReadError(f"{src}: {what} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    rows = ((n, text.strip()) for n, text in enumerate(lines, start=1))
    rows = [(n, text) for n, text in rows if text and not text.startswith("#")]
    if not rows:
        raise FileReadError(f"{src}: {what} has no header line (the first line names the columns)")
    head_line, head = rows[0]
    sep = next((c for c in ",;\t" if c in head), None)

    def fields(text):
        return [f.strip().strip('"').strip() for f in (text.split(sep) if sep else text.split())]
    names = fields(head)
    where = {}
    for param, header in columns.items():
        hits = [i for i, name in enumerate(names) if name == header]
        if len(hits) != 1:
            problem = "no column" if not hits else "more than one column"
            raise FileReadError(f"{src}: line {head_line}: {problem} named {shown(header)} ({param}); the header "
                                f"has {', '.join(shown(n) for n in names[:12])}{', ...' if len(names) > 12 else ''}")
        where[param] = hits[0]
    if len(rows) - 1 > max_rows:
        raise FileReadError(f"{src}: {what} has {len(rows) - 1} data rows, more than the limit of {max_rows} "
                            f"(resample the series)")
    out = [[] for _ in columns]
    for n, text in rows[1:]:
        cells = fields(text)
        for k, (param, i) in enumerate(where.items()):
            cell = cells[i] if i < len(cells) else ""
            try:
                value = float(cell)
            except ValueError:
                raise FileReadError(f"{src}: line {n}: column {shown(columns[param])}: cannot read {shown(cell)} "
                                    f"as a number") from None
            if not math.isfinite(value):
                raise FileReadError(f"{src}: line {n}: column {shown(columns[param])}: {shown(cell)} is not a finite number")
            if param == increasing and out[k] and value <= out[k][-1]:
                raise FileReadError(f"{src}: line {n}: column {shown(columns[param])}: {value!r} is not greater than "
                                    f"the previous {out[k][-1]!r} (it must increase strictly)")
            out[k].append(value)
    return out


def shown(value, limit: int = SHOWN_LIMIT) -> str:
    """repr(value) for a message: printable (repr escapes control characters) and at most ``limit``
    characters; reprlib bounds the work, so the repr of a huge or deeply nested value is never built."""
    text = _REPR.repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def shown_key(key, limit: int = 64) -> str:
    """A key or name from a file as it appears in a message: as is if it is a short printable
    string, else :func:`shown`."""
    return key if isinstance(key, str) and 0 < len(key) <= limit and key.isprintable() else shown(key)


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother = 3, SHOWN_LIMIT, SHOWN_LIMIT
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 6
