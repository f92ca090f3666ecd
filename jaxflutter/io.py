"""Files the library writes: atomic writes, input fingerprints and layout TOML.

Every file a study, sweep or checkpoint writes goes through `atomic_write_*`: the content is
written to a temporary file in the same folder and moved into place with `os.replace`, so a
killed process or two processes writing the same path never leave a partial file behind.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import tempfile
import tomllib
from pathlib import Path

import tomli_w


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write `data` to `path` atomically (temporary file + `os.replace`); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphans(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp",
                               dir=path.parent)
    try:
        # mkstemp makes the file owner-only (0600); give it the mode a plain open() would.
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _remove_orphans(path: Path) -> None:
    """Remove the temporary files of writers of `path` that were killed (SIGKILL) before they
    could clean up: their names carry the writer's PID, and that process no longer exists. A
    live writer's temporary is left alone."""
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split(".", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            tmp.unlink(missing_ok=True)
        except PermissionError:  # another user's live process
            pass


def _umask() -> int:
    mask = os.umask(0o022)  # reading the umask means setting it: put it straight back
    os.umask(mask)
    return mask


def atomic_write_text(path, text: str) -> Path:
    """Write `text` (UTF-8) to `path` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def fingerprint(data) -> str:
    """SHA-256 of `data` (plain JSON-able data) in canonical JSON: the key that says whether a
    cached or checkpointed result was made from the same inputs."""
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"), default=float)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def write_layout(path, layout) -> Path:
    """A layout file (TOML, read back by `read_layout`) from a `PatchLayout` or its plain-data
    form (`jaxflutter.piezo.layout_to_dict`)."""
    from .piezo import PatchLayout, layout_to_dict

    data = layout_to_dict(layout) if isinstance(layout, PatchLayout) else dict(layout)
    return atomic_write_text(path, tomli_w.dumps(data))


def read_layout(path, mesh: tuple[int, int], material_name: str | None = None):
    """The `PatchLayout` of a layout file on a `mesh` (`jaxflutter.piezo.layout_from_dict`);
    `material_name` is used where the file names none. A ValueError names the file."""
    from .piezo import layout_from_dict

    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"layout: cannot read {path}: {err}") from None
    return layout_from_dict(data, mesh, material_name)
