"""Sharded sweeps on 4 simulated CPU devices give the unsharded numbers; with
shared_steps=False each shard gives what an unsharded chunk of its rows gives. JAX fixes
its device count at import, so the check runs in a fresh interpreter."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

#: Long integration checks: in `make test-all`, not in `make test`.
pytestmark = pytest.mark.slow

SCRIPT = textwrap.dedent("""
    import json
    import numpy as np
    import jax
    import jaxflutter as jf
    from jaxflutter import sweep
    from jaxflutter.cases import load_case

    assert jax.device_count() == 4
    case = load_case("isotropic-ss").replace(mesh=(6, 6))
    model = jf.assemble(case.panel)
    rom = jf.reduced_model(model, jf.natural_mode_basis(model, 2, families=1))
    lams = np.linspace(250.0, 1150.0, 7)  # 7 points: padded to 8 on 4 devices
    s = jf.LCOSettings(duration=20.0, window=4.0, samples=512)
    plain = jf.lco_sweep(rom, lams, 0.0, 0.01, s, progress=False)
    sharded = jf.lco_sweep(rom, lams, 0.0, 0.01, s, progress=False, devices=4)
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()).reshape(2, 2), ("a", "b"))
    on_mesh = jf.lco_sweep(rom, lams, 0.0, 0.01, s, progress=False, devices=mesh)
    # Own steps per device: each shard of 2 rows (the 7th padded) is solved as an unsharded
    # chunk of 2 would be.
    own = jf.lco_sweep(rom, lams, 0.0, 0.01, s, progress=False, devices=4, shared_steps=False)
    by_two = jf.lco_sweep(rom, lams, 0.0, 0.01, s, progress=False, chunk_size=2)
    # The batch really is split: the jitted chunk's output lives on all four devices.
    batch = jax.sharding.NamedSharding(sweep.batch_mesh(4), jax.sharding.PartitionSpec("batch"))
    out = sweep._batch(rom, jax.device_put(lams[:4], batch), jax.device_put(lams[:4] * 0, batch),
                       0.01, s)
    print(json.dumps({
        "devices": len(out["w_max_over_h"].sharding.device_set),
        "status": [jf.outcome_name(x.outcome) for x in (plain, sharded, on_mesh)],
        "w": [plain.w_max_over_h.tolist(), sharded.w_max_over_h.tolist(),
              on_mesh.w_max_over_h.tolist()],
        "participation": [plain.participation.tolist(), sharded.participation.tolist()],
        "own": [by_two.w_max_over_h.tolist(), own.w_max_over_h.tolist(),
                jf.outcome_name(by_two.outcome), jf.outcome_name(own.outcome)],
    }))
""")


def test_sharded_sweep_equals_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu")
    done = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["devices"] == 4
    plain, sharded, on_mesh = out["w"]
    assert out["status"][0] == out["status"][1] == out["status"][2]
    assert "lco" in out["status"][0] and "flat" in out["status"][0]  # λ_cr = 343 (2 NMs)
    for other in (sharded, on_mesh):
        for a, b in zip(plain, other):
            assert (a is None and b is None) or abs(a - b) <= 1e-12 * max(1.0, abs(a))
    for a, b in zip(*out["participation"]):
        assert max(abs(x - y) for x, y in zip(a, b)) <= 1e-12
    by_two, own, status_by_two, status_own = out["own"]
    assert status_by_two == status_own == out["status"][0]
    for a, b, c in zip(by_two, own, plain):
        assert (a is None and b is None) or abs(a - b) <= 1e-12 * max(1.0, abs(a))
        assert (a is None and c is None) or abs(a - c) <= 1e-6 * max(1.0, abs(c))  # tolerances
