"""Checkpoint files of the design runs: a JSON header and a pytree's leaves, written atomically.

A tree checkpoint is `MAGIC`, the header's length (8 bytes, little-endian), the header (JSON,
with the SHA-256 of the payload) and the payload, `equinox.tree_serialise_leaves` of the tree.
The checksum and the leaves' shapes and dtypes (checked against the tree to restore into)
detect a truncated or corrupt file, which is then discarded with a warning; a file whose key
is not the run's is refused.
"""

from __future__ import annotations

import hashlib
import io
import json
import warnings
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from .io import atomic_write_bytes, atomic_write_text, fingerprint

MAGIC = b"jaxflutter checkpoint 1\n"


class CorruptCheckpoint(Exception):
    """A checkpoint file that cannot be read back whole."""


def save_tree(path: Path, header: dict, tree) -> None:
    """Write the checkpoint of `tree` (its array leaves) with the JSON-able `header`."""
    buffer = io.BytesIO()
    eqx.tree_serialise_leaves(buffer, tree)
    payload = buffer.getvalue()
    head = json.dumps({**header, "sha256": hashlib.sha256(payload).hexdigest()}).encode()
    atomic_write_bytes(path, MAGIC + len(head).to_bytes(8, "little") + head + payload)


def _read(path: Path) -> tuple[dict, bytes]:
    """(header, payload); `ValueError` for a file that is no checkpoint, `CorruptCheckpoint`
    for a truncated or damaged one."""
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        if MAGIC.startswith(data):
            raise CorruptCheckpoint("truncated in its header")
        raise ValueError(f"checkpoint: {path} is not a jaxflutter checkpoint (an .npz of an "
                         "older version?); remove it or choose another file")
    start = len(MAGIC) + 8
    if len(data) < start:
        raise CorruptCheckpoint("truncated in its header")
    end = start + int.from_bytes(data[len(MAGIC):start], "little")
    try:
        header = json.loads(data[start:end].decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise CorruptCheckpoint("its header is not JSON") from None
    if not isinstance(header, dict) or "sha256" not in header:
        raise CorruptCheckpoint("its header has no checksum")
    payload = data[end:]
    if hashlib.sha256(payload).hexdigest() != header["sha256"]:
        raise CorruptCheckpoint("its data do not match their checksum (truncated?)")
    return header, payload


def _restore(payload: bytes, like):
    """The leaves of `payload` in the structure of `like`, same shapes and dtypes."""
    buffer = io.BytesIO(payload)
    try:
        tree = eqx.tree_deserialise_leaves(buffer, like)
    except Exception as error:  # whatever np.load makes of bad bytes
        raise CorruptCheckpoint(f"its leaves do not load ({type(error).__name__})") from None
    if buffer.tell() != len(payload):
        raise CorruptCheckpoint("it holds more leaves than the run's state")
    for old, new in zip(jax.tree_util.tree_leaves(like), jax.tree_util.tree_leaves(tree),
                        strict=True):
        if eqx.is_array(old) and (np.shape(old) != np.shape(new)
                                  or np.dtype(old.dtype) != np.dtype(new.dtype)):
            raise CorruptCheckpoint("its leaves do not have the run's shapes")
    return tree


def _discard(path: Path, why: str) -> None:
    warnings.warn(f"checkpoint: {path} is corrupt ({why}); it is ignored, the run starts "
                  "afresh and overwrites it", RuntimeWarning, stacklevel=3)


def load_tree(path: Path, key: str, like, what: str) -> tuple[dict, object] | None:
    """(header, tree) of the checkpoint at `path` for the run `key`, the tree restored into
    the structure of `like`; None if there is none, or (with a warning) if it is corrupt. A
    checkpoint of another run (`what` names the kind) is a `ValueError`."""
    if not path.exists():
        return None
    try:
        header, payload = _read(path)
        if header.get("key") != key:
            raise ValueError(f"checkpoint: {path} belongs to another {what}; remove it or "
                             "choose another file")
        return header, _restore(payload, like)
    except CorruptCheckpoint as error:
        _discard(path, str(error))
        return None


def save_json(path: Path, data: dict) -> None:
    """A JSON checkpoint (`data` holds the run's "key"), with the checksum of its contents,
    written atomically."""
    data = json.loads(json.dumps(data))  # as it will read back
    atomic_write_text(path, json.dumps({**data, "sha256": fingerprint(data)}))


def _parse(path: Path) -> dict | None:
    """The JSON object in `path`, or None (with a warning) if it is not one."""
    try:
        data = json.loads(path.read_bytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        _discard(path, "not JSON, truncated?")
        return None
    if not isinstance(data, dict):
        _discard(path, "not a JSON object")
        return None
    return data


def _verified(path: Path, data: dict) -> dict | None:
    """`data` without its checksum if that matches, else None (with a warning)."""
    checksum = data.pop("sha256", None)
    if checksum != fingerprint(data):
        _discard(path, "its contents do not match their checksum")
        return None
    return data


def load_json(path: Path, key: str, what: str, fields: tuple[str, ...]) -> dict | None:
    """The JSON checkpoint at `path` (`save_json`) for the run `key` (it must hold `fields`);
    None if there is none, or (with a warning) if it is truncated or corrupt (not JSON, or
    contents that do not match their checksum); a `ValueError` if it belongs to another
    run."""
    data = _parse(path) if path.exists() else None
    if data is None:
        return None
    if data.get("key") != key:
        raise ValueError(f"checkpoint: {path} belongs to another {what}; remove it or choose "
                         "another file")
    data = _verified(path, data)
    missing = [] if data is None else [f for f in fields if f not in data]
    if missing:
        _discard(path, f"it lacks {', '.join(missing)}")
        return None
    return data


def save_result(path: Path, key, result) -> None:
    """A cached result of a study step (JSON-able `result`, made from the inputs `key`), with
    the checksum of its contents, written atomically (`save_json`)."""
    save_json(path, {"key": key, "result": result})


def load_result(path: Path, key):
    """The result cached at `path` by `save_result` if it was made from the inputs `key`; None if
    there is none or it is another inputs' (to be recomputed), or, with a warning, if the file
    is damaged (not JSON, no checksum, contents that do not match it)."""
    data = _parse(path) if path.exists() else None
    data = None if data is None else _verified(path, data)
    if data is None or "result" not in data:
        return None
    return data["result"] if data.get("key") == json.loads(json.dumps(key)) else None
