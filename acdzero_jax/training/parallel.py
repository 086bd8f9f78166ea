"""Data parallelism for the trainers: the environment batch sharded over a device mesh, one
process or several (``jax.distributed``), and the host-side helpers a multi-host run needs."""
from __future__ import annotations

import dataclasses

import jax
import numpy as np

_BATCHED_FIELDS = ("env_state", "timestep", "ep_score", "buffer", "pending")


def mesh_for(n_devices: int):
    """A 1-D ``("data",)`` mesh over the first ``n_devices`` devices (0 = all, across processes)."""
    from jax.sharding import Mesh

    devices = jax.devices()
    n = len(devices) if n_devices == 0 else n_devices
    if n > len(devices):
        raise ValueError(f"--devices {n}: only {len(devices)} device(s) available "
                         f"({', '.join(sorted({d.platform for d in devices}))})")
    return Mesh(np.array(devices[:n]), ("data",))


def jit_sharded(init, update, n_envs: int, n_devices: int):
    """``jit`` of ``init``/``update`` with the environment batch sharded over a device mesh.

    Parameters, optimiser states and the PRNG key are replicated; every leaf of the runner's
    environment fields (states, timesteps, running scores; DQN's buffers) is split along its
    leading (environment) axis. XLA's SPMD partitioner turns the loss's reductions into
    cross-device reductions, so gradients are averaged by the compiler. With one device this is
    plain ``jax.jit``. Works across processes after ``jax.distributed.initialize``.
    Returns ``(init_j, update_j, shardings)`` (``shardings`` is None without a mesh).
    """
    if n_devices == 1 and jax.process_count() == 1:
        return jax.jit(init), jax.jit(update), None
    from jax.sharding import NamedSharding, PartitionSpec as P

    mesh = mesh_for(n_devices)
    n = mesh.devices.size
    if n_envs % n:
        raise ValueError(f"n_envs ({n_envs}) must be divisible by the number of devices ({n})")
    replicated = NamedSharding(mesh, P())
    split_env = NamedSharding(mesh, P("data"))
    shape = jax.eval_shape(init, jax.random.key(0))

    fields = {}
    for f in dataclasses.fields(shape):
        leaf = getattr(shape, f.name)
        split = f.name in _BATCHED_FIELDS
        fields[f.name] = jax.tree.map(
            lambda x, split=split: split_env if split and x.ndim > 0 and x.shape[0] == n_envs else replicated, leaf)
    shardings = shape.replace(**fields)
    init_j = jax.jit(init, out_shardings=shardings)
    update_j = jax.jit(update, in_shardings=(shardings,), out_shardings=(shardings, replicated))
    return init_j, update_j, shardings


def _is_key(x) -> bool:
    """A typed PRNG key array (these cannot go through numpy)."""
    return jax.dtypes.issubdtype(getattr(x, "dtype", np.float32), jax.dtypes.prng_key)


def place(tree, shardings):
    """Put host arrays (e.g. a restored checkpoint, identical in every process) onto ``shardings``."""
    if shardings is None:
        return tree

    def put(x, s):
        if _is_key(x):
            return jax.device_put(x, s)
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, s, lambda idx: x[idx])

    return jax.tree.map(put, tree, shardings)


def barrier(name: str, timeout_s: int = 3600):
    """Wait until every process reaches ``name`` (the coordination service's barrier, not a
    collective: CPU collectives give up if a peer arrives 30 s late, e.g. still compiling)."""
    if jax.process_count() == 1:
        return
    from jax._src import distributed

    distributed.global_state.client.wait_at_barrier(name, timeout_s * 1000)


def gather(tree):
    """Fully addressable host copy of a (possibly multi-process sharded) pytree."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    def one(x):
        if _is_key(x):  # gathered through their key data
            impl = jax.random.key_impl(x)
            data = multihost_utils.process_allgather(jax.random.key_data(x), tiled=True)
            return jax.random.wrap_key_data(data, impl=impl)
        return multihost_utils.process_allgather(x, tiled=True)

    return jax.tree.map(one, tree)
