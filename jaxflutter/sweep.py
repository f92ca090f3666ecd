"""Vectorised LCO sweeps over dynamic pressure λ (and yaw), run in chunks with a progress bar.
Each chunk is one jitted solve of the stacked reduced models (`jaxflutter.simulate.lco_batch`,
a vmapped vector field); each finished chunk is written to the output file (`.npz`, replaced
atomically), and a sweep restarted with the same file and inputs resumes after the last
finished chunk.

**Scale-out.** `devices` (a count, or a `jax.sharding.Mesh`) shards each chunk's batch axis over
devices: the chunk is padded to a multiple of the device count (repeating its last row, which
leaves the step control unchanged) and placed with a `NamedSharding` over all mesh axes; the
model is replicated. Two ways to solve it:

- `shared_steps=True` (default): the same jitted solve, partitioned by XLA. The stacked solve
  shares its steps across the chunk (a max-norm all-reduce per step), so a sharded sweep gives
  the unsharded sweep's numbers to the bit, whatever the device count.
- `shared_steps=False`: each device solves its own shard (`jax.shard_map`) with its own steps
  and no communication until the end — the scale-out mode. Each row is then the unsharded
  sweep's with `chunk_size` = the shard's size (to the bit), and within the tolerances of the
  shared-step one.

Across hosts, call `jax.distributed.initialize()` in every process first and pass a `Mesh`
over `jax.devices()` (all hosts' devices); every process runs the same script with the same
inputs, and each gets the whole result (README).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ._checks import check_finite_arrays
from .io import atomic_write_bytes
from .outcome import (
    Outcome,
    outcome_from_index,
    outcome_index,
    outcome_name,
    raise_failures,
)
from .rom import ReducedModel
from .simulate import LCOSettings, check_lco_inputs, lco_batch

_FIELDS = ("w_max_over_h", "w_max_over_h_panel", "frequency_rad_s", "participation", "outcome")
#: Every outcome's name in index order: a sweep file records them and is read only if they match.
_OUTCOME_NAMES = outcome_name(np.arange(len(Outcome)))


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """One row per (λ, yaw): `lam`, `yaw` (N,), `w_max_over_h`, `w_max_over_h_panel`,
    `frequency_rad_s` (N,), `participation` (N, n), `outcome` (an `Outcome` of batch shape
    (N,): `outcome_name(result.outcome)` names them, `result.outcome == Outcome.lco` masks)."""

    lam: np.ndarray
    yaw: np.ndarray
    w_max_over_h: np.ndarray
    w_max_over_h_panel: np.ndarray
    frequency_rad_s: np.ndarray
    participation: np.ndarray
    outcome: Outcome

    def status_names(self) -> list[str]:
        """Each row's outcome name (`outcome_name(self.outcome)`)."""
        return outcome_name(self.outcome)

    def rows(self) -> list[dict]:
        """Plain rows (JSON-ready); measures that are not LCO results are `None`; `status` is the
        row's outcome name."""
        names = outcome_name(self.outcome)
        out = []
        for k in range(self.lam.size):
            def num(v):
                v = float(v)
                return v if np.isfinite(v) else None

            out.append({
                "lam": float(self.lam[k]), "yaw": float(self.yaw[k]),
                "w_max_over_h": num(self.w_max_over_h[k]),
                "w_max_over_h_panel": num(self.w_max_over_h_panel[k]),
                "frequency_rad_s": num(self.frequency_rad_s[k]),
                "participation": [num(p) for p in self.participation[k]],
                "status": names[k]})
        return out


def _result(arrays: dict, stop=None) -> SweepResult:
    """The `SweepResult` of the sweep's stored arrays (outcomes as indices), rows [:stop]."""
    fields = {k: np.asarray(arrays[k])[:stop] for k in ("lam", "yaw", *_FIELDS)}
    fields["outcome"] = outcome_from_index(fields["outcome"])
    return SweepResult(**fields)


def _check_format(path: Path, stored) -> None:
    """Refuse a sweep file without outcome indices or with other outcome names (one written
    before outcomes were recorded, whose `status` codes meant something else)."""
    names = json.loads(str(stored["meta"])).get("outcome_names") if "meta" in stored else None
    if "outcome" not in stored or names != list(_OUTCOME_NAMES):
        raise ValueError(f"out: {path} is a sweep file of another format (no outcome indices "
                         "with this version's outcome names, e.g. old `status` codes); remove "
                         "it or choose another file")


@eqx.filter_jit
def _batch(rom, lams, yaws, ca, settings):
    r = lco_batch(rom, lams, yaws, ca, settings)
    fields = {f: getattr(r, f) for f in _FIELDS}
    fields["outcome"] = outcome_index(r.outcome)
    return fields


def batch_mesh(devices) -> jax.sharding.Mesh:
    """A one-axis ("batch") mesh of the first `devices` devices, or `devices` if it is a Mesh."""
    if isinstance(devices, jax.sharding.Mesh):
        return devices
    count = int(devices)
    available = jax.devices()
    if not 1 <= count <= len(available):
        raise ValueError(f"devices must lie in 1..{len(available)} (the devices JAX sees), "
                         f"got {devices!r}")
    return jax.sharding.Mesh(np.asarray(available[:count]), ("batch",))


@eqx.filter_jit
def _shard_local_batch(rom, lams, yaws, ca, settings, mesh):
    """`_batch` solved shard by shard: every device stacks only its own rows."""
    P = jax.sharding.PartitionSpec
    rows = P(tuple(mesh.axis_names))
    arrays, static = eqx.partition(rom, eqx.is_array)

    def local(arrays, lams, yaws, ca):
        return _batch(eqx.combine(arrays, static), lams, yaws, ca, settings)

    # check_vma off: the solver's while loop mixes replicated and per-shard values, which is
    # what is wanted here (no collective inside).
    return jax.shard_map(local, mesh=mesh, in_specs=(P(), rows, rows, P()), out_specs=rows,
                         check_vma=False)(arrays, lams, yaws, ca)


def _sharded_batch(rom, lams, yaws, ca, settings, mesh, shared_steps=True):
    """`_batch` with the batch axis sharded over every axis of `mesh` (padded to fit)."""
    P = jax.sharding.PartitionSpec
    size = lams.size
    pad = -size % mesh.size
    lams = np.concatenate([lams, np.repeat(lams[-1:], pad)])
    yaws = np.concatenate([yaws, np.repeat(yaws[-1:], pad)])
    batch = jax.sharding.NamedSharding(mesh, P(tuple(mesh.axis_names)))
    replicated = jax.sharding.NamedSharding(mesh, P())
    arrays, static = eqx.partition(rom, eqx.is_array)
    rom = eqx.combine(jax.device_put(arrays, replicated), static)
    solve = _batch if shared_steps else functools.partial(_shard_local_batch, mesh=mesh)
    res = solve(rom, jax.device_put(lams, batch), jax.device_put(yaws, batch),
                jax.device_put(jnp.asarray(float(ca)), replicated), settings)
    if jax.process_count() > 1:  # a multi-host mesh: gather every shard to every process
        from jax.experimental import multihost_utils

        res = multihost_utils.process_allgather(res, tiled=True)
    return {f: np.asarray(v)[:size] for f, v in res.items()}


def _fingerprint(rom: ReducedModel, ca: float, settings: LCOSettings, inputs) -> str:
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(eqx.filter(rom, eqx.is_array)):
        h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    h.update(json.dumps([float(ca), dataclasses.asdict(settings), inputs], sort_keys=True,
                        default=str).encode())
    return h.hexdigest()


def _save(path: Path, arrays: dict, done: int, fingerprint: str, meta: dict) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays, done=np.int64(done), fingerprint=np.array(fingerprint),
             meta=np.array(json.dumps(meta)))
    atomic_write_bytes(path, buffer.getvalue())


def _read(path: Path) -> dict | None:
    """All arrays of a sweep file, or None (with a warning) if it is damaged: a truncated zip,
    a member whose CRC-32 does not match, bytes that are no .npz."""
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: np.array(f[k]) for k in f.files}
    except Exception as error:  # whatever zipfile or NumPy make of damaged bytes
        warnings.warn(f"out: {path} is damaged ({type(error).__name__}: {error}); it is "
                      "ignored, the sweep starts afresh and overwrites it", RuntimeWarning,
                      stacklevel=4)
        return None


def _resume(path: Path, arrays: dict, fingerprint: str) -> int:
    """Rows already finished in the sweep file at `path`, copied into `arrays`; 0 for a damaged
    file (`_read`); a `ValueError` for a file of another sweep or format."""
    old = _read(path)
    if old is None:
        return 0
    _check_format(path, old)
    if not (str(old.get("fingerprint")) == fingerprint and np.array_equal(old["lam"], arrays["lam"])
            and np.array_equal(old["yaw"], arrays["yaw"])):
        raise ValueError(f"out: {path} holds a different sweep; remove it or choose another "
                         "file")
    done = int(old.get("done", -1))
    if not (0 <= done <= arrays["lam"].size
            and all(k in old and old[k].shape == v.shape for k, v in arrays.items())):
        warnings.warn(f"out: {path} is damaged (its rows do not match the sweep); it is "
                      "ignored, the sweep starts afresh and overwrites it", RuntimeWarning,
                      stacklevel=3)
        return 0
    for k in arrays:
        arrays[k] = old[k]
    return done


def lco_sweep(rom: ReducedModel, lams, yaws=0.0, ca=0.0,
              settings: LCOSettings = LCOSettings(), *, chunk_size: int = 256,
              out: str | Path | None = None, progress: bool = True,
              inputs: dict | None = None, devices=None,
              shared_steps: bool = True, throw: bool = False) -> SweepResult:
    """LCO measures at every λ in `lams` (yaw `yaws`, degrees: a scalar or one per λ).

    **Arguments:**

    - `rom`, `ca`, `settings`: the reduced model, C_a, and how each run is made and judged.
    - `chunk_size`: points per vmapped batch (one compile per distinct chunk length).
    - `out`: an `.npz` file; each finished chunk is written to it, and if it already holds
      finished chunks of the same sweep (same model, λ, yaw, C_a, settings and `inputs`) the
      sweep resumes after them. A file of another sweep is an error, never overwritten.
    - `inputs`: what the result records as its inputs (e.g. `Case.inputs()` and the basis).
    - `devices`: None (the default device), a device count or a `jax.sharding.Mesh`: each
      chunk's batch is sharded over them (module docstring).
    - `shared_steps`: with `devices`, True solves each chunk with one step sequence (sharded ==
      unsharded to the bit); False lets each device's shard take its own steps, with no
      communication per step (module docstring).
    - `throw`: raise a `RuntimeError` naming each λ whose run failed (diverged,
      max_steps_reached, solver_failed) and its outcome, at the first chunk that has one
      (before that chunk is written to `out`); False (the default) records every outcome and
      goes on.

    **Returns:** a `SweepResult`.
    """
    lams = np.atleast_1d(np.asarray(lams, dtype=float))
    if lams.ndim != 1 or lams.size == 0:
        raise ValueError("lams must be a non-empty 1-D array of dynamic pressures")
    yaws = np.broadcast_to(np.asarray(yaws, dtype=float), lams.shape).copy()
    check_lco_inputs(lams, yaws, ca)
    check_finite_arrays("rom", rom)
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be positive, got {chunk_size}")
    mesh = None if devices is None else batch_mesh(devices)
    n, total = rom.size, lams.size
    arrays = {"lam": lams, "yaw": yaws,
              "w_max_over_h": np.full(total, np.nan), "w_max_over_h_panel": np.full(total, np.nan),
              "frequency_rad_s": np.full(total, np.nan),
              "participation": np.full((total, n), np.nan),
              "outcome": np.full(total, -1, dtype=np.int32)}
    done = 0
    meta = {"ca": float(ca), "settings": dataclasses.asdict(settings), "inputs": inputs,
            "outcome_names": list(_OUTCOME_NAMES)}
    fingerprint = _fingerprint(rom, ca, settings, inputs)
    path = None if out is None else Path(out)
    if path is not None and path.exists():
        done = _resume(path, arrays, fingerprint)
    with tqdm(total=total, initial=done, desc="LCO sweep", unit="λ",
              disable=not progress) as bar:
        while done < total:
            stop = min(done + int(chunk_size), total)
            if mesh is None:
                res = _batch(rom, jnp.asarray(lams[done:stop]), jnp.asarray(yaws[done:stop]),
                             jnp.asarray(float(ca)), settings)
            else:
                res = _sharded_batch(rom, lams[done:stop], yaws[done:stop], ca, settings, mesh,
                                     shared_steps)
            if throw:
                raise_failures(np.asarray(res["outcome"]), lams[done:stop], "lco_sweep")
            for f in _FIELDS:
                arrays[f][done:stop] = np.asarray(res[f])
            bar.update(stop - done)
            done = stop
            if path is not None:
                _save(path, arrays, done, fingerprint, meta)
    return _result(arrays)


def load_sweep(path: str | Path) -> tuple[SweepResult, dict]:
    """A sweep file's finished rows and its metadata (inputs, settings, C_a, outcome names).
    A `ValueError` for a damaged file or one of another format (`lco_sweep`'s `out`)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        f = _read(Path(path))
    if f is None:
        raise ValueError(f"out: {path} is damaged (truncated, or its checksums do not match)")
    _check_format(Path(path), f)
    return _result(f, int(f["done"])), json.loads(str(f["meta"]))
