"""How much adaptid reads of a file before it refuses it.

A configuration is a few kilobytes, a state file a few more, a recording up to
gigabytes; a file beyond its limit (or an endless one, such as /dev/zero) is
refused with one line, before the memory runs out. The limits are in MiB, and
the environment variable ADAPTID_MAX_READ_MB raises (or lowers) all of them.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

MIB = 1 << 20
LIMITS_MB = {"configuration": 16, "state": 256, "estimates": 256, "data": 8192}
ENV = "ADAPTID_MAX_READ_MB"
CHUNK = 1 << 22


def limit_bytes(kind: str) -> int:
    """The limit for a file of this kind, in bytes (ADAPTID_MAX_READ_MB when set)."""
    text = os.environ.get(ENV, "").strip()
    if text:
        try:
            mb = float(text)
        except ValueError:
            mb = -1.0
        if mb > 0:
            return int(mb * MIB)
    return LIMITS_MB[kind] * MIB


def read_limited(path: str | Path, kind: str, error: type[Exception]) -> bytes:
    """The bytes of ``path``, refused with ``error`` (one line naming the file) beyond the limit
    of its kind; FileNotFoundError, IsADirectoryError and other OSErrors pass through."""
    limit = limit_bytes(kind)
    parts, size = [], 0
    with open(path, "rb") as f:
        st = os.fstat(f.fileno())
        regular = stat.S_ISREG(st.st_mode) and st.st_size > 0  # (a file of /proc reports size 0)
        if regular and st.st_size > limit:
            size = st.st_size  # refused unread
        elif regular:  # one buffer of the file's size, not blocks joined
            data = f.read()
            if len(data) <= limit:
                return data
            size = len(data)  # it grew while it was read
        else:
            while size <= limit:
                block = f.read(min(CHUNK, limit + 1 - size))
                if not block:
                    break
                parts.append(block)
                size += len(block)
    if size > limit:
        raise error(f"{path}: larger than the {limit / MIB:g} MiB read for a {kind} file (set {ENV} to read more)")
    return b"".join(parts)


__all__ = ["ENV", "LIMITS_MB", "limit_bytes", "read_limited"]


def read_json(path: str | Path, kind: str, error: type[Exception], what: str, missing: str = "no such file"):
    """The JSON value of a file read with read_limited; every failure one line with ``error``:
    "<path>: <missing>", "is a directory, not <what>", "not <what> (the reason)"."""
    import json

    try:
        return json.loads(read_limited(path, kind, error).decode("utf-8"))
    except error:
        raise  # beyond the limit: read_limited's own line
    except FileNotFoundError:
        raise error(f"{path}: {missing}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a directory, not {what}") from None
    except RecursionError:
        raise error(f"{path}: not {what} (nested too deeply)") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise error(f"{path}: not {what} ({type(e).__name__})") from None
