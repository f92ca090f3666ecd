"""Scale-out benchmark: one LCO sweep (`isotropic-ss`, 2 AEMs, 12×12, 256 λ) sharded over 1, 2, …
devices up to the cores this machine has (on CPU: simulated devices,
`XLA_FLAGS=--xla_force_host_platform_device_count=N`, one process per count because JAX fixes
the device count at start-up). Each count runs in its own interpreter; the time is the compiled
sweep's median of `--repeat`, compile apart. Parallel efficiency = t(1) / (N t(N)). With more
than one device, both solves: steps shared across the chunk (an all-reduce per step; the
1-device numbers to the bit) and each device's shard on its own steps (`shared_steps=False`).

Multi-host (not run here): start the same script on every host with
`jax.distributed.initialize(coordinator_address="host0:12345", num_processes=P, process_id=i)`
before anything else, build `mesh = jax.sharding.Mesh(np.asarray(jax.devices()), ("batch",))`
and call `jf.lco_sweep(rom, lams, ..., devices=mesh)`; every process gets the whole result
(README, "Scale-out").

Run: `.venv/bin/python benchmarks/bench_scale.py [--points 256] [--repeat 3] [--max-devices N]`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import textwrap

WORKER = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, {bench!r})
    import jax, numpy as np
    import jaxflutter as jf
    from _timing import median_time
    from jaxflutter.cases import build_reduced_model, load_case

    devices, points, repeat = {devices}, {points}, {repeat}
    case = load_case("isotropic-ss")
    _, rom = build_reduced_model(case)
    lams = np.linspace(550.0, 1400.0, points)

    rows = []
    for shared in ((True,) if devices == 1 else (True, False)):
        def run():
            return jf.lco_sweep(rom, lams, 0.0, float(case.ca), progress=False,
                                chunk_size=points, devices=None if devices == 1 else devices,
                                shared_steps=shared)

        t = time.perf_counter(); first = run(); compile_s = time.perf_counter() - t
        rows.append({{"devices": jax.device_count(), "shared_steps": shared,
                     "seconds": median_time(run, repeat), "first_call": compile_s,
                     "w": first.w_max_over_h.tolist()}})
    print(json.dumps(rows))
""")


def _run(devices: int, points: int, repeat: int) -> dict:
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}",
               JAX_PLATFORMS="cpu")
    code = WORKER.format(bench=os.path.dirname(os.path.abspath(__file__)), devices=devices,
                         points=points, repeat=repeat)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=256)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--max-devices", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    counts = [1]
    while counts[-1] * 2 <= args.max_devices:
        counts.append(counts[-1] * 2)
    if counts[-1] != args.max_devices:
        counts.append(args.max_devices)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()}; "
          f"{args.points} λ, 2 AEMs, median of {args.repeat}")
    results = [row for n in counts for row in _run(n, args.points, args.repeat)]
    base = results[0]
    print("| devices | steps | sweep s | first call s | speed-up | efficiency | "
          "max abs. ΔW/h vs 1 device |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        speedup = base["seconds"] / r["seconds"]
        diff = max(abs(a - b) for a, b in zip(base["w"], r["w"]) if a is not None)
        steps = "shared" if r["shared_steps"] else "own per device"
        print(f"| {r['devices']} | {steps} | {r['seconds']:.3f} | {r['first_call']:.2f} | "
              f"{speedup:.2f} | {speedup / r['devices']:.2f} | {diff:.1e} |")


if __name__ == "__main__":
    main()
