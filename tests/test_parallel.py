"""Data parallelism: a sharded update equals the unsharded one; a 2-process jax.distributed run.

Both spawn fresh Python processes that compile the update from scratch (minutes on 2 cores), so
they carry the `multiprocess` marker: `make test-parallel` runs them, the default suite does not.
"""
import os
import socket
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SHARDED = textwrap.dedent("""
    import jax, numpy as np
    from acdzero_jax.config import PPOConfig
    from acdzero_jax.training.ppo import TrainConfig, make_train
    from acdzero_jax.training.parallel import jit_sharded
    from acdzero_jax.agent.networks import NETWORK_PRESETS
    assert len(jax.devices()) == 4
    cfg = TrainConfig(net=NETWORK_PRESETS["smoke"], n_envs=8, rollout_steps=4, ppo=PPOConfig(n_epochs=1, n_minibatches=2),
                      unroll_steps=2)
    tr = make_train(cfg)
    init, update = tr.init, tr.update
    runs = []
    for n in (1, 4):
        i, u, _ = jit_sharded(init, update, cfg.n_envs, n)
        r, m = u(i(jax.random.key(0)))
        runs.append((r, m))
    (r1, m1), (r4, m4) = runs
    assert "data" in str(r4.env_state.t.sharding)
    for a, b in zip(jax.tree.leaves(r1.params), jax.tree.leaves(r4.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(float(m1["loss"]), float(m4["loss"]), rtol=1e-4)
    print("OK")
""")


def _run(code, env_extra, timeout=600):
    env = dict(os.environ, **env_extra)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, env=env,
                          cwd=ROOT)


@pytest.mark.multiprocess
def test_update_sharded_over_4_cpu_devices_matches_unsharded():
    out = _run(SHARDED, {"XLA_FLAGS": "--xla_force_host_platform_device_count=4"})
    assert out.returncode == 0 and "OK" in out.stdout, out.stderr[-3000:]


DIST = textwrap.dedent("""
    import sys, jax
    pid, port = int(sys.argv[1]), sys.argv[2]
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(f"127.0.0.1:{port}", num_processes=2, process_id=pid)
    from acdzero_jax.config import PPOConfig
    from acdzero_jax.training.ppo import TrainConfig, make_train
    from acdzero_jax.training.parallel import jit_sharded
    from acdzero_jax.agent.networks import NETWORK_PRESETS
    cfg = TrainConfig(net=NETWORK_PRESETS["smoke"], n_envs=4, rollout_steps=4, ppo=PPOConfig(n_epochs=1, n_minibatches=2),
                      unroll_steps=1, devices=0)
    tr = make_train(cfg)
    init, update = tr.init, tr.update
    i, u, _ = jit_sharded(init, update, cfg.n_envs, 0)
    r, m = u(i(jax.random.key(0)))
    print("LOSS", float(m["loss"]), "UPDATES", int(r.update))
    jax.distributed.shutdown()
""")


@pytest.mark.multiprocess
def test_two_process_distributed_update():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    procs = [subprocess.Popen([sys.executable, "-c", DIST, str(i), str(port)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT) for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (o, e) in zip(procs, outs):
        assert p.returncode == 0, e[-3000:]
    losses = [float(o.split("LOSS")[1].split()[0]) for o, _ in outs]
    assert losses[0] == losses[1] and all("UPDATES 1" in o for o, _ in outs)
