"""Atomic outputs (every file or folder a stage writes appears whole or not at all) and the one
reader of JSON / JSON Lines inputs (a bad file is one ``InputError`` naming the line)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator

from socialnav_moe.errors import InputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, is_dir: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling of ``path``; rename it to ``path`` only if the block succeeds.

    With ``is_dir`` the temporary is a fresh directory and an existing ``path`` directory is
    replaced. On any exception the temporary is removed and ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if is_dir:
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    else:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        tmp = Path(name)
    # mkstemp/mkdtemp are owner-only; outputs get the usual permissions under the umask.
    tmp.chmod((0o777 if is_dir else 0o666) & ~_umask())
    try:
        yield tmp
        if is_dir and path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
        raise


def write_jsonl(path: str | os.PathLike, records: Iterable[dict]) -> int:
    """Write records as JSON Lines (sorted keys, UTF-8) atomically; return the count."""
    n = 0
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        for rec in records:
            fh.write(json.dumps(rec, ensure_ascii=False, sort_keys=True) + "\n")
            n += 1
    return n


def write_json(path: str | os.PathLike, obj: object) -> None:
    """Write one JSON document (indented, sorted keys) atomically."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=2, sort_keys=True, ensure_ascii=False) + "\n",
                             encoding="utf-8")


# ----------------------------------------------------------------------------- reading
# The one reader of JSON and JSON Lines files: every bad file is one InputError naming the file,
# the line and the problem. Callers check the records' contents themselves.
def json_type(value: object) -> str:
    """``an object``, ``an array``, ``a string``, ... : the JSON kind of a parsed value."""
    return {dict: "an object", list: "an array", str: "a string", bool: "a boolean",
            int: "a number", float: "a number", type(None): "null"}.get(type(value),
                                                                        type(value).__name__)


def read_text(path: str | os.PathLike, *, missing: str = "file not found",
              expected: str = "a file") -> str:
    """A file's UTF-8 text (a leading BOM dropped); an InputError for a folder (``is a
    directory, expected <expected>``), a missing file (``missing``), an unreadable one or bytes
    that are not UTF-8 (naming the line)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(path, f"is a directory, expected {expected}")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, missing) from None
    except OSError as exc:
        raise InputError(path, f"cannot read file: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputError(path, f"not UTF-8 text (byte 0x{data[exc.start]:02x})",
                         record=f"line {line}") from None
    return text.removeprefix("\ufeff")


TOO_DEEP = "JSON nested too deeply (deeper than Python's recursion limit)"


def parse_json(text: str, path: str | os.PathLike) -> Any:
    """One JSON document; a syntax error or a nesting deeper than the parser can follow is an
    InputError naming ``path`` and the line."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(path, f"malformed JSON: {exc.msg} (column {exc.colno})",
                         record=f"line {exc.lineno}") from None
    except RecursionError:
        raise InputError(path, TOO_DEEP) from None


def parse_jsonl(text: str, path: str | os.PathLike, *, objects: bool = True) -> list[tuple[int, Any]]:
    """``(line number, value)`` of each non-blank line of JSON Lines ``text``; a bad line is an
    InputError naming ``path`` and the line, and so (with ``objects``) is a value that is not a
    JSON object."""
    out = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            value = json.loads(line)
        except json.JSONDecodeError as exc:
            hint = " (a JSON file must be an array of records or one object per line)" \
                if n == 1 and line.lstrip().startswith("{") else ""
            raise InputError(path, f"malformed JSON line: {exc.msg} (column {exc.colno}){hint}",
                             record=f"line {n}") from None
        except RecursionError:
            raise InputError(path, TOO_DEEP, record=f"line {n}") from None
        if objects and not isinstance(value, dict):
            raise InputError(path, f"a JSON Lines record must be an object, got {json_type(value)}",
                             record=f"line {n}")
        out.append((n, value))
    return out


def read_json(path: str | os.PathLike, *, missing: str = "file not found") -> Any:
    """The JSON document in ``path`` (see :func:`read_text` for the file errors)."""
    return parse_json(read_text(path, missing=missing, expected="a JSON file"), path)


def read_jsonl_lines(path: str | os.PathLike, *, missing: str = "file not found",
                     objects: bool = True) -> list[tuple[int, Any]]:
    """``(line number, record)`` of each non-blank line of a JSON Lines file, for callers whose
    own checks name the line (:func:`parse_jsonl`, :func:`read_text`)."""
    return parse_jsonl(read_text(path, missing=missing, expected="a JSON Lines file"), path,
                       objects=objects)


def read_jsonl(path: str | os.PathLike, *, missing: str = "file not found",
               objects: bool = True) -> list:
    """The records of a JSON Lines file, blank lines skipped (:func:`read_jsonl_lines`)."""
    return [value for _, value in read_jsonl_lines(path, missing=missing, objects=objects)]
