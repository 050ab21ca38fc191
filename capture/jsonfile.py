"""Versioned JSON files: atomic writing and one checking loader.

Every file the pipeline writes carries ``"format": "markerless.<kind>"`` and
``"version": N``. :func:`write_json` writes through a temporary file in the same
folder and renames it into place, so a crash never leaves a partial file and an
existing file is only replaced by a complete one. :func:`read_json` checks the
format and version and turns truncated or malformed JSON into a
:class:`~capture.errors.FileFormatError` naming the file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from capture.errors import FileFormatError

__all__ = ["write_json", "read_json", "atomic_write_bytes", "atomic_path", "require", "default_mode"]


def default_mode(directory: bool = False) -> int:
    """Permission bits a plain ``open()``/``mkdir()`` would give under the current umask.

    Temporary files and folders are created private (0600/0700); what is renamed into place
    gets these bits instead, so outputs look like any other file the user writes.
    """
    mask = os.umask(0)
    os.umask(mask)
    return (0o777 if directory else 0o666) & ~mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, fsync, rename).

    Returns
    -------
    Path
        The path written.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return path


class atomic_path:
    """Context manager giving a temporary path that is renamed onto ``path`` on success.

    On an exception the temporary file is removed and ``path`` is left untouched.

    Examples
    --------
    >>> with atomic_path("out.glb") as tmp:   # doctest: +SKIP
    ...     write_glb(tmp)
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".tmp" + self.path.suffix, dir=self.path.parent
        )
        os.close(fd)
        self.tmp = Path(name)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self.tmp is not None  # internal invariant, set in __enter__
        if exc_type is None:
            try:
                if self.tmp.exists():
                    os.chmod(self.tmp, default_mode())
                os.replace(self.tmp, self.path)
            except BaseException:
                self.tmp.unlink(missing_ok=True)
                raise
        else:
            self.tmp.unlink(missing_ok=True)
        return False


def _reject_nonfinite(obj: Any, where: str = "") -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"non-finite number at {where or 'top level'}")
    if isinstance(obj, dict):
        for k, v in obj.items():
            _reject_nonfinite(v, f"{where}.{k}" if where else str(k))
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _reject_nonfinite(v, f"{where}[{i}]")


def write_json(path: str | os.PathLike, obj: dict, *, allow_nan: bool = False, indent: int | None = 1) -> Path:
    """Write a versioned markerless JSON document atomically.

    Parameters
    ----------
    path : path-like
        Destination; its folder is created if needed.
    obj : dict
        Must contain ``"format"`` and ``"version"``.
    allow_nan : bool
        If False (default) a NaN or infinity anywhere is an error; per-point failures
        should then be written as ``null``.
    """
    if "format" not in obj or "version" not in obj:
        raise ValueError("write_json: document needs 'format' and 'version' keys")
    if not allow_nan:
        try:
            _reject_nonfinite(obj)
        except ValueError as e:
            raise FileFormatError(path, f"refusing to write {e}; use null for failed values") from None
    text = json.dumps(obj, indent=indent, allow_nan=allow_nan)
    return atomic_write_bytes(path, (text + "\n").encode("utf-8"))


def read_json(path: str | os.PathLike, *, format: str, versions: tuple[int, ...] = (1,)) -> dict:
    """Read a markerless JSON document and check its format and version.

    Parameters
    ----------
    path : path-like
    format : str
        Expected ``"format"`` value, e.g. ``"markerless.rig"``.
    versions : tuple of int
        Versions this reader understands.

    Raises
    ------
    FileFormatError
        Missing file, truncated or malformed JSON, wrong format or unsupported version.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"cannot read file ({e})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise FileFormatError(
            path, f"not valid JSON (truncated or corrupt?) at line {e.lineno} column {e.colno}: {e.msg}"
        ) from None
    if not isinstance(doc, dict):
        raise FileFormatError(path, "expected a JSON object at the top level")
    got = doc.get("format")
    if got != format:
        raise FileFormatError(path, f"expected '{format}', found {got!r}", field="format")
    ver = doc.get("version")
    if ver not in versions:
        raise FileFormatError(
            path,
            f"unsupported version {ver!r}; this markerless reads version(s) {', '.join(map(str, versions))}",
            field="version",
        )
    return doc


def require(doc: dict, key: str, path: str | os.PathLike, *, prefix: str = "", types: type | tuple = object):
    """Return ``doc[key]`` or raise a FileFormatError naming the field.

    Parameters
    ----------
    doc : dict
        The (sub-)document.
    key : str
        Field name.
    path : path-like
        File for the message.
    prefix : str
        Dotted path of ``doc`` within the file, e.g. ``"cameras[3]"``.
    types : type or tuple of types
        Accepted Python types of the value.
    """
    field = f"{prefix}.{key}" if prefix else key
    if not isinstance(doc, dict) or key not in doc:
        raise FileFormatError(path, "missing", field=field)
    val = doc[key]
    if not isinstance(val, types):
        raise FileFormatError(path, f"wrong type {type(val).__name__}", field=field)
    return val
