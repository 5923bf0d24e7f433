"""Safe reading of torch files: `torch.load(weights_only=True)` with one-line reasons.

`safe_torch_load` never runs code from the file: weights_only loading refuses every global that
is not a tensor or plain data. When it refuses, the error names the global the file asked for
(found in torch's message, or by scanning the pickle's opcodes with `pickletools`, which parses
without importing or calling anything), so a malicious file reads as refused for safety, not as
corrupted. Torch's own messages are quoted by their first sentence, never cut inside a word.
"""

from __future__ import annotations

import io
import pickle
import pickletools
import re
import warnings
import zipfile
from collections.abc import Sequence
from typing import Any

import torch

from rccm_verify.errors import CheckpointError

__all__ = ["safe_torch_load"]

_NAME = re.compile(r"[A-Za-z_][\w.]*")
_TORCH_MODULES = ("torch", "collections")  # what torch.save writes for tensors and state dicts
_OS_MODULES = ("posix", "nt")  # os.system pickles as posix.system (nt.system on Windows)


def _pickle_stream(raw: bytes) -> bytes:
    """The pickle inside a torch zip archive (`<folder>/data.pkl`), else the bytes themselves."""
    if raw[:4] == b"PK\x03\x04":
        try:
            with zipfile.ZipFile(io.BytesIO(raw)) as archive:
                name = next((n for n in archive.namelist() if n.endswith("/data.pkl")), None)
                return archive.read(name) if name else b""
        except (zipfile.BadZipFile, OSError, ValueError, EOFError):
            return b""
    return raw


def _named_globals(raw: bytes) -> list[str]:
    """`module.name` of every global the pickle in `raw` names, read with `pickletools` (which
    only parses the opcodes: nothing is imported or called); stops at the first bad opcode."""
    found, strings = [], []
    try:
        for op, arg, _ in pickletools.genops(_pickle_stream(raw)):
            if op.name in ("GLOBAL", "INST") and isinstance(arg, str):
                found.append(arg.replace(" ", "."))
            elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
                found.append(f"{strings[-2]}.{strings[-1]}")
            if isinstance(arg, str) and "UNICODE" in op.name:
                strings.append(arg)
    except Exception:  # noqa: BLE001 - truncated or foreign bytes end the scan, nothing else
        pass
    return [g for g in found if _NAME.fullmatch(g)]


def _shown_global(name: str) -> str:
    module, _, attr = name.rpartition(".")
    return f"os.{attr}" if module in _OS_MODULES else name


def _first_sentence(text: str) -> str:
    """The first line of `text` up to its first sentence end, never cut inside a word."""
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    sentence = re.split(r"(?<=[.!?])\s", line, maxsplit=1)[0]
    if len(sentence) > 160:
        sentence = sentence[:160].rsplit(" ", 1)[0] + " ..."
    return sentence.rstrip(".")


def _load_failure(exc: Exception, raw: bytes) -> str:
    """One line saying why `torch.load(weights_only=True)` failed (torch's text is long)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    found = re.search(r"GLOBAL ([\w.]+)", text)
    refused = found.group(1) if found else None
    if refused is None and isinstance(exc, pickle.UnpicklingError):
        foreign = [g for g in _named_globals(raw) if g.split(".")[0] not in _TORCH_MODULES]
        refused = foreign[0] if foreign else None
    if refused is not None:
        return (f"refused for safety: the file asks to load a Python global that is not allowed "
                f"({_shown_global(refused)}); checkpoints are read with weights_only=True, which "
                "loads tensors and plain data only (a checkpoint of the public reference code "
                "is converted with `python -m certify import-reference`)")
    if isinstance(exc, pickle.UnpicklingError):
        return "not a torch checkpoint (foreign or corrupted data)"
    cause = _first_sentence(text) or type(exc).__name__
    return f"the file is truncated or corrupted ({cause})"


def safe_torch_load(raw: bytes, what: str, allow: Sequence[Any] = ()) -> Any:
    """`torch.load(weights_only=True)` of the bytes `raw` on the CPU, with the extra globals
    `allow`; any failure raises `CheckpointError` `cannot load <what>: <one-line reason>`.

    Torch's warning about the pickle protocol of foreign bytes is not shown: the error says it.
    """
    try:
        with warnings.catch_warnings(), torch.serialization.safe_globals(list(allow)):
            warnings.filterwarnings("ignore", message=r"Detected pickle protocol",
                                    category=UserWarning)
            return torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types here (pickle, zip, EOF, runtime)
        raise CheckpointError(f"cannot load {what}: {_load_failure(exc, raw)}") from None
