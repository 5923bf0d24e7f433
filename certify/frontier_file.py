"""Frontier files: a stopped search's state as plain arrays, written atomically and checked on
reading, so a run can resume exactly where it stopped (`certify.worst_case.frontier`,
`certify.gridding.frontier` say what their arrays are).

Format: a NumPy `.npz` archive, read with `allow_pickle=False` (plain arrays only, never a
pickle), holding the caller's arrays, `settings` (the run's settings as JSON, sorted keys; its
`format` names the kind of frontier) and `digest`, the SHA-256 of the settings' text and of
every array's name, dtype, shape and bytes in name order. Reading refuses with one line
(`InputError`) a missing, unreadable, incomplete, corrupt or foreign file, or one written by a
run with other settings. The digest detects corruption, not a deliberate forgery by someone who
recomputes it: a frontier is a file this toolkit writes for itself. `fingerprint(obj)` is the
SHA-256 the frontiers' settings use to name the plant data and networks a run read.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.io.atomic import atomic_path

__all__ = ["FRONTIER_FILES", "arrays_digest", "check_settings", "fingerprint", "read_arrays",
           "refuse", "write_arrays"]

# The file each resumable stage of `certify run` keeps in the run's folder when it stops short.
FRONTIER_FILES = {"c1_grid": "grid_c1.frontier.npz", "metric_grid": "grid_metric.frontier.npz",
                  "worst_case": "worst_case.frontier.npz"}

_RESERVED = ("settings", "digest")


def arrays_digest(arrays: dict[str, np.ndarray], settings_text: str) -> str:
    """SHA-256 (hex) of `settings_text` and of every array's name, dtype, shape and bytes."""
    h = hashlib.sha256(settings_text.encode())
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def write_arrays(path: str | os.PathLike[str], settings: dict[str, Any],
                 arrays: dict[str, np.ndarray]) -> None:
    """Write `arrays` (plain numeric or bool arrays), `settings` (JSON-ready, with a `format`
    key) and their digest to `path` atomically: a crash never leaves half a file there."""
    clash = [k for k in _RESERVED if k in arrays]
    if clash or "format" not in settings:
        raise ValueError(f"frontier arrays may not be named {clash}; settings need a format")
    if any(np.asarray(a).dtype.hasobject for a in arrays.values()):
        raise ValueError("frontier arrays must be plain arrays (no objects)")
    text = json.dumps(settings, sort_keys=True)
    digest = arrays_digest(arrays, text)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, settings=np.array(text), digest=np.array(digest), **arrays)


def refuse(path: str | os.PathLike[str], why: str) -> InputError:
    """The one-line error for a frontier at `path` that cannot be resumed, and `why`."""
    return InputError(f"frontier file {path}: {why}; delete it or run without --resume")


def read_arrays(path: str | os.PathLike[str], fmt: str,
                required: Iterable[str] = ()) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """`(settings, arrays)` of the frontier at `path`: its digest checked, its settings' format
    `fmt`, every name in `required` present; else `InputError` (one line)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise InputError(f"--resume: no frontier file {path} (nothing to resume)") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, AttributeError) as exc:
        raise refuse(path, f"unreadable ({type(exc).__name__})") from None
    missing = [k for k in (*_RESERVED, *required) if k not in arrays]
    if missing:
        raise refuse(path, f"missing {', '.join(missing)}")
    text, digest = arrays.pop("settings"), arrays.pop("digest")
    if text.dtype.kind != "U" or text.ndim or digest.dtype.kind != "U" or digest.ndim:
        raise refuse(path, "its settings or digest are not text")
    if arrays_digest(arrays, str(text)) != str(digest):
        raise refuse(path, "its contents do not match its SHA-256 (corrupt)")
    try:
        stored = json.loads(str(text))
    except ValueError:
        raise refuse(path, "its settings are not JSON") from None
    if not isinstance(stored, dict) or stored.get("format") != fmt:
        raise refuse(path, f"it is not a frontier of this kind ({fmt!r})")
    return stored, arrays


def check_settings(path: str | os.PathLike[str], stored: dict[str, Any],
                   wanted: dict[str, Any]) -> None:
    """`InputError` (one line, naming the keys that differ) unless `stored == wanted` as JSON."""
    if json.dumps(stored, sort_keys=True) != json.dumps(wanted, sort_keys=True):
        diff = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
        raise refuse(path, f"it was written by a run with other settings ({', '.join(diff)})")


def _feed(h: Any, value: Any, seen: set[int]) -> None:
    """Add the bytes that identify `value` (tensors, numbers, text, containers, objects by
    their attributes) to the hash `h`, tagged by type so no two values share them."""
    if isinstance(value, Tensor):
        t = value.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}:".encode() + t.numpy().tobytes())
    elif isinstance(value, float):
        h.update(f"F{value.hex()};".encode())
    elif value is None or isinstance(value, (bool, int, str)):
        h.update(f"{type(value).__name__}{value!r};".encode())
    elif isinstance(value, (tuple, list, dict)) or hasattr(value, "__dict__"):
        if id(value) in seen:
            raise TypeError(f"cannot fingerprint a cycle through {type(value).__name__}")
        seen.add(id(value))
        if isinstance(value, (tuple, list)):
            items: list[Any] = [("", v) for v in value]
        else:
            items = sorted((value if isinstance(value, dict) else vars(value)).items())
        h.update(f"{type(value).__qualname__}[{len(items)}".encode())
        for key, item in items:
            h.update(f"|{key}=".encode())
            _feed(h, item, seen)
        h.update(b"]")
        seen.discard(id(value))
    else:
        raise TypeError(f"cannot fingerprint a {type(value).__name__}")


def fingerprint(obj: Any) -> str:
    """SHA-256 (hex) of every tensor and number `obj` holds, attribute by attribute."""
    h = hashlib.sha256()
    _feed(h, obj, set())
    return h.hexdigest()
