"""Checkpoint files: atomic writes, a checksum, a fingerprint of the run, clear refusals.

A checkpoint is a dict of tensors and JSON strings (so ``torch.load(weights_only=True)``
opens it) with a ``version``, the ``fingerprint`` of the run that wrote it and a SHA-256
``checksum`` of everything else. :class:`~vptorch.PolicySearch` builds and reads the dict;
this module writes it, reads it back and says why it refuses one: the file is damaged (cut
short, empty, not a checkpoint, bytes flipped), or another run wrote it (the differing
fields named).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
from pathlib import Path

import torch

__all__ = ["HINT", "CheckpointError", "CheckpointMismatchError", "check_fingerprint",
           "check_intact", "checksum", "fingerprint_of", "read_checkpoint",
           "write_checkpoint"]

#: What to do about a refused checkpoint (``--fresh`` is the train/ scripts' option).
HINT = "delete it, or pass --fresh to a train/ script"


class CheckpointError(ValueError):
    """A checkpoint that is damaged or was written by another run."""


class CheckpointMismatchError(CheckpointError):
    """A checkpoint written by a run with another fingerprint."""


def checksum(state: dict) -> str:
    """SHA-256 of a state dict's contents (all but the checksum), in a fixed order."""
    h = hashlib.sha256()
    for key in sorted(k for k in state if k != "checksum"):
        value = state[key]
        h.update(key.encode())
        if isinstance(value, torch.Tensor):
            h.update(str((value.dtype, tuple(value.shape))).encode())
            h.update(value.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
        else:
            h.update(repr(value).encode())
    return h.hexdigest()


def check_intact(state, version: int) -> None:
    """Refuse (:class:`CheckpointError`) a state of another version or a wrong checksum."""
    if not isinstance(state, dict) or "version" not in state:
        # A dict without a version, or None, was "unsupported checkpoint version None".
        got = f"a dict without 'version' (keys {sorted(map(str, state))[:5]})" if isinstance(
            state, dict) else type(state).__name__
        raise CheckpointError(f"state must be a PolicySearch.state_dict() (a dict with "
                              f"'version' {version}), got {got}")
    if state["version"] != version:
        raise CheckpointError(f"unsupported checkpoint version {state['version']!r} (this "
                              f"vptorch writes version {version})")
    try:
        intact = state["checksum"] == checksum(state)
    except (KeyError, TypeError, AttributeError, RuntimeError) as err:
        raise CheckpointError(f"checkpoint lacks a field or holds a wrong type ({err})"
                              ) from err
    if not intact:
        raise CheckpointError("its checksum does not match its contents")


def check_fingerprint(stored: dict, current: dict) -> None:
    """Refuse (:class:`CheckpointMismatchError`) a fingerprint that differs from ``current``,
    naming every differing field (``run_config``, the caller's own, first)."""
    fields = sorted(set(stored) | set(current), key=lambda k: (k != "run_config", k))
    differing = [k for k in fields if stored.get(k) != current.get(k)]
    if differing:
        details = "; ".join(f"{k}: checkpoint {stored.get(k)!r}, this run "
                            f"{current.get(k)!r}" for k in differing)
        raise CheckpointMismatchError(f"it was written by another run ({details})")


def _file_path(path: str | os.PathLike) -> Path:
    """``path`` as a Path, refused if it is a directory (a checkpoint is one file)."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"checkpoint {path} is a directory; give a file's path, "
                                f"e.g. {path / 'search.pt'}")
    return path


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The state stored in ``path``; :class:`CheckpointError` naming the path if unreadable."""
    path = _file_path(path)
    try:
        return torch.load(path, weights_only=True)
    except Exception as err:  # torch raises many kinds for a truncated or garbled file
        if isinstance(err, EOFError):
            reason = "the file is empty or cut short"
        elif isinstance(err, pickle.UnpicklingError):  # not torch's weights_only advice
            reason = "its contents are not a checkpoint's tensors and JSON"
        else:
            reason = _first_line(err)
        raise CheckpointError(f"checkpoint {path} is damaged ({reason}); {HINT}") from err


def _first_line(err: BaseException) -> str:
    """An exception as one short line: its type and its message's first line."""
    lines = str(err).splitlines()
    return f"{type(err).__name__}: {lines[0][:120] if lines else ''}"


def write_checkpoint(state: dict, path: str | os.PathLike) -> None:
    """Write ``state`` to ``path`` atomically (a crash mid-write leaves the previous file).

    Missing directories are created. A path that cannot be written raises ``OSError``
    naming it (torch's own error for an unopenable file names no path).
    """
    path = _file_path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(state, tmp)
        os.replace(tmp, path)
    except BaseException as err:  # a failed or interrupted write leaves no half file behind
        with contextlib.suppress(OSError):  # nor a second error: the parent may be a file
            tmp.unlink(missing_ok=True)
        if isinstance(err, OSError | RuntimeError):
            reason = _first_line(err)
            if "strerror: " in reason:  # torch's "[enforce fail at …] open file failed …"
                reason = reason.rsplit("strerror: ", 1)[1]
            raise OSError(f"cannot write checkpoint {path} ({reason}); give the path of a "
                          "file in a writable directory") from err
        raise


def fingerprint_of(state: dict) -> dict:
    """The fingerprint a checkpoint's state carries."""
    return json.loads(state["fingerprint"])
