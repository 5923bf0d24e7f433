"""Restricted reading of the NNRCCM PVTOL checkpoint files (Sharma, Zhao, Hovakimyan).

The files are PyTorch zip archives (`<folder>/data.pkl`, pickle protocol 2, and one raw
little-endian float32 storage `<folder>/data/<key>` per tensor). `torch.load(weights_only=True)`
refuses them (they pickle an `argparse.Namespace` and numpy scalars), and `weights_only=False`
would run whatever the pickle names. `load_nnrccm_file` unpickles with a `pickle.Unpickler`
whose `find_class` allows exactly the globals the model files name:
`collections.OrderedDict`, `argparse.Namespace`, `torch._utils._rebuild_tensor_v2`,
`torch.FloatStorage`, and for the CCM file `numpy.core.multiarray.scalar`, `numpy.dtype`,
`_codecs.encode`. Tensors are rebuilt here from the storage bytes (float32, contiguous, offset
0, as every tensor of these files is); torch's own rebuild functions are never called. Any other
global (a pickled module of a controller file, or `os.system`) is refused with one line.
"""

from __future__ import annotations

import argparse
import codecs
import collections
import io
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rccm_verify.errors import CheckpointError

__all__ = ["ALLOWED_GLOBALS", "load_nnrccm_file"]


class _FloatStorage:
    """Stands for `torch.FloatStorage` in persistent ids (never instantiated)."""


def _numpy_scalar() -> Any:
    core = getattr(np, "_core", None) or np.core
    return core.multiarray.scalar


def _rebuild_tensor(storage: np.ndarray, offset: int, size: tuple[int, ...],
                    stride: tuple[int, ...], requires_grad: bool, hooks: Any,
                    *metadata: Any) -> torch.Tensor:
    """A float32 tensor of `size` from a storage array: contiguous and at offset 0 only."""
    size, stride = tuple(size), tuple(stride)
    expect, acc = [], 1
    for dim in reversed(size):
        expect.insert(0, acc)
        acc *= dim
    if offset != 0 or (acc > 1 and stride != tuple(expect)) or acc > storage.size:
        raise pickle.UnpicklingError(f"tensor of size {size}, stride {stride}, offset {offset} "
                                     "is not a contiguous view of its storage")
    return torch.from_numpy(storage[:acc].copy()).reshape(size)


ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("argparse", "Namespace"): argparse.Namespace,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch", "FloatStorage"): _FloatStorage,
    ("numpy.core.multiarray", "scalar"): _numpy_scalar(),
    ("numpy", "dtype"): np.dtype,
    ("_codecs", "encode"): codecs.encode,
}


class _Refused(pickle.UnpicklingError):
    """A global outside `ALLOWED_GLOBALS`."""


class _Unpickler(pickle.Unpickler):
    """`find_class` from `ALLOWED_GLOBALS` only; storages read from the archive."""

    def __init__(self, stream: io.BytesIO, archive: zipfile.ZipFile, folder: str) -> None:
        super().__init__(stream)
        self._archive, self._folder = archive, folder

    def find_class(self, module: str, name: str) -> Any:
        found = ALLOWED_GLOBALS.get((module, name))
        if found is None:
            shown = f"os.{name}" if module in ("posix", "nt") else f"{module}.{name}"
            raise _Refused(shown)
        return found

    def persistent_load(self, pid: Any) -> np.ndarray:
        if (not isinstance(pid, tuple) or len(pid) != 5 or pid[0] != "storage"
                or pid[1] is not _FloatStorage or pid[3] != "cpu"):
            raise pickle.UnpicklingError(f"unexpected storage record {pid!r:.80}")
        key, numel = str(pid[2]), int(pid[4])
        raw = self._archive.read(f"{self._folder}/data/{key}")
        if len(raw) != 4 * numel:
            raise pickle.UnpicklingError(f"storage {key}: {len(raw)} bytes for {numel} floats")
        return np.frombuffer(raw, dtype="<f4").astype(np.float32)


def load_nnrccm_file(path: str | os.PathLike[str]) -> Any:
    """The unpickled object of an NNRCCM checkpoint file (a dict for the model files);
    `CheckpointError` with one line for a missing, foreign or refused file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such file")
    try:
        with zipfile.ZipFile(path) as archive:
            pkl = [n for n in archive.namelist() if n.endswith("/data.pkl")]
            if len(pkl) != 1:
                raise CheckpointError(f"{path}: not a PyTorch zip archive (no single data.pkl)")
            folder = pkl[0][: -len("/data.pkl")]
            stream = io.BytesIO(archive.read(pkl[0]))
            return _Unpickler(stream, archive, folder).load()
    except _Refused as exc:
        raise CheckpointError(
            f"{path}: refused for safety: the pickle asks for the global {exc}, which a model "
            "file of this format does not hold (allowed: "
            + ", ".join(f"{m}.{n}" for m, n in ALLOWED_GLOBALS) + ")") from None
    except CheckpointError:
        raise
    except (pickle.UnpicklingError, zipfile.BadZipFile, KeyError, EOFError, ValueError,
            TypeError, OSError) as exc:
        raise CheckpointError(f"{path}: not a readable NNRCCM checkpoint "
                              f"({type(exc).__name__}: {str(exc)[:120]})") from None
