"""Run folders: config, full training state (exact resume) and the policy (for evaluation).

Layout of a run folder::

    config.json          the TrainConfig (+ preset, seed) that made the run
    metrics.jsonl        one JSON line per update (appended; truncated to the checkpoint on resume;
                         a finished run kept in ``results/`` holds it gzipped, metrics.jsonl.gz:
                         ``archive_run``)
    checkpoint/state.msgpack.gz, checkpoint/meta.json   full RunnerState (params, optimiser, envs,
                         key, DQN's replay buffer), gzipped (``state.msgpack`` from older runs
                         still loads)
    policy.msgpack, policy.json                      stacked agent parameters + what they are
    learning_curve.png

States are serialised with ``flax.serialization`` (msgpack), gzipped at level 1 (DQN's replay
buffer of bool/int8 observations packs 9x: 176 -> 19 MB, in ~2 s); PRNG keys are stored as their
raw key data. Policies and states record the observation they were trained on (``obs_version``:
``obs_graph.OBS_VERSION`` for graph networks, ``obs_flat.OBS_VERSION`` for flat ones; files from
before the field existed are version 1) and refuse to load under another.
"""
from __future__ import annotations

import gzip
import json
import os
from pathlib import Path

import jax
import numpy as np
from flax import serialization

FORMAT = "acdzero-jax/1"
DIVERGED_FILE = "diverged.json"  # in a run folder: training stopped at a non-finite value (experiments.cc4_train)


class CheckpointError(RuntimeError):
    pass


def metrics_path(run_dir: str | Path) -> Path | None:
    """The run's per-update metrics file (``metrics.jsonl``, else ``metrics.jsonl.gz``), or None."""
    run_dir = Path(run_dir)
    for name in ("metrics.jsonl", "metrics.jsonl.gz"):
        if (run_dir / name).exists():
            return run_dir / name
    return None


def read_metrics(run_dir: str | Path) -> list[dict]:
    """The run's per-update metrics, one dict per update, from ``metrics.jsonl`` or its gzipped
    form; ``[]`` when the run has none."""
    path = metrics_path(run_dir)
    if path is None:
        return []
    text = gzip.decompress(path.read_bytes()).decode() if path.suffix == ".gz" else path.read_text()
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def read_diverged(run_dir: str | Path) -> dict | None:
    """Where the run's training stopped at a non-finite loss, gradient or parameter (``update``,
    ``what``, ``last_checkpoint``, ``train_seconds`` before that update), or None if it did not."""
    path = Path(run_dir) / DIVERGED_FILE
    return json.loads(path.read_text()) if path.exists() else None


def _round_floats(value, digits: int):
    if isinstance(value, float) and np.isfinite(value) and value != 0.0:
        return float(f"{value:.{digits}g}")
    return value


def archive_run(run_dir: str | Path, digits: int = 6, keep_state: bool = False, stopped: bool = False) -> dict:
    """Make a finished run folder fit to commit: ``metrics.jsonl`` becomes ``metrics.jsonl.gz``
    with its floats kept to ``digits`` significant digits (what the reports read -- scores,
    env-steps, wall-clock -- is unchanged at the precision they print), and, unless
    ``keep_state``, the resumable ``checkpoint/`` and the ``snapshots/`` are removed: the policy,
    config, evaluations and curves stay. A run whose checkpoint is short of its planned updates is
    refused (it could still be resumed) unless ``stopped`` says it was stopped on purpose or its
    training diverged (:func:`read_diverged`: resuming would meet the same non-finite value). Returns
    what was done (bytes before and after)."""
    import shutil

    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise CheckpointError(f"{run_dir}: not a run folder (no config.json)")
    meta = run_dir / "checkpoint" / "meta.json"
    if meta.exists() and not (keep_state or stopped or read_diverged(run_dir)):
        saved = json.loads((run_dir / "config.json").read_text())
        from acdzero_jax.config import from_dict

        planned = from_dict(saved["train"]).n_updates
        update = json.loads(meta.read_text()).get("update", 0)
        budget = saved.get("saving", {}).get("max_minutes")  # a run given a wall-clock budget ends there
        spent = sum(r.get("seconds", 0.0) for r in read_metrics(run_dir)[:update]) if budget else 0.0
        if update < planned and not (budget and spent >= 60 * budget):
            raise CheckpointError(f"{run_dir}: the run is at update {update} of {planned} and could still be resumed; "
                                  f"archive it when it has finished, or say it was stopped on purpose (stopped=True, "
                                  f"--stopped)")
    done = {"run": str(run_dir)}
    path = metrics_path(run_dir)
    if path is not None:
        rows = read_metrics(run_dir)
        text = "".join(json.dumps({k: _round_floats(v, digits) for k, v in row.items()}) + "\n" for row in rows)
        before = path.stat().st_size
        _atomic_write(run_dir / "metrics.jsonl.gz", gzip.compress(text.encode(), compresslevel=9, mtime=0))
        if path.name == "metrics.jsonl":
            path.unlink()
        done["metrics_bytes"] = [before, (run_dir / "metrics.jsonl.gz").stat().st_size]
    if not keep_state:
        for sub in ("checkpoint", "snapshots"):
            if (run_dir / sub).is_dir():
                shutil.rmtree(run_dir / sub)
                done.setdefault("removed", []).append(sub)
    return done


def obs_version(net) -> dict:
    """``{"observation": kind, "obs_version": n}`` of the observation a network reads (``net``: its
    ``NetworkConfig``, or "mlp" for DQN's Q-network)."""
    from acdzero_jax.envs.cc4 import obs_flat

    if net == "mlp" or net.representation == "mlp":
        return {"observation": "flat", "obs_version": obs_flat.OBS_VERSION}
    return {"observation": "graph", "obs_version": net.obs_version}


def _check_obs(where, saved: dict, expect: dict | None):
    if not expect:
        return
    got = saved.get("obs_version", 1)
    if got != expect["obs_version"]:
        raise CheckpointError(
            f"{where}: made for {expect['observation']} observation version {got}, but its network config reads "
            f"version {expect['obs_version']} (acdzero_jax/envs/cc4/obs_{expect['observation']}.py, OBS_VERSION); the network "
            f"was trained on other inputs -- retrain it, or evaluate it with the code version that made it")


def _keys_to_data(tree):
    return jax.tree.map(lambda x: jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x,
                        tree)


def _atomic_write(path: Path, data: bytes):
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# The state's file, and the name older checkpoints used (plain msgpack), which still load.
STATE_FILE, OLD_STATE_FILE = "state.msgpack.gz", "state.msgpack"


def state_file(run_dir: str | Path) -> Path | None:
    """The run's checkpointed state file (``checkpoint/state.msgpack.gz``, else the older
    ``checkpoint/state.msgpack``), or None when the run has no checkpoint."""
    d = Path(run_dir) / "checkpoint"
    return next((d / n for n in (STATE_FILE, OLD_STATE_FILE) if (d / n).exists()), None)


def read_state_dict(run_dir: str | Path) -> dict:
    """The checkpointed state as the nested dict msgpack stores (either file format)."""
    path = state_file(run_dir)
    if path is None:
        raise CheckpointError(f"no checkpoint in {Path(run_dir) / 'checkpoint'} (expected {STATE_FILE} and meta.json)")
    data = path.read_bytes()
    return serialization.msgpack_restore(gzip.decompress(data) if path.name == STATE_FILE else data)


def write_state_dict(run_dir: str | Path, raw: dict):
    """Write a state dict as the run's checkpointed state (gzipped; an older plain file is removed)."""
    d = Path(run_dir) / "checkpoint"
    d.mkdir(parents=True, exist_ok=True)
    _atomic_write(d / STATE_FILE, gzip.compress(serialization.msgpack_serialize(raw), compresslevel=1, mtime=0))
    (d / OLD_STATE_FILE).unlink(missing_ok=True)


def save_state(run_dir: str | Path, runner, meta: dict):
    d = Path(run_dir) / "checkpoint"
    write_state_dict(run_dir, serialization.to_state_dict(jax.device_get(_keys_to_data(runner))))
    _atomic_write(d / "meta.json", json.dumps({"format": FORMAT, **meta}, indent=1).encode())


def load_state(run_dir: str | Path, template, obs: dict | None = None):
    """Restore a RunnerState into the structure of ``template`` (from ``init``); ``obs``
    (:func:`obs_version`) must match the observation the state was trained on."""
    d = Path(run_dir) / "checkpoint"
    if state_file(run_dir) is None or not (d / "meta.json").exists():
        raise CheckpointError(f"no checkpoint in {d} (expected {STATE_FILE} and meta.json)")
    meta = json.loads((d / "meta.json").read_text())
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{d}: unknown checkpoint format {meta.get('format')!r} (expected {FORMAT})")
    _check_obs(d, meta, obs)
    target = jax.device_get(_keys_to_data(template))
    try:
        raw = read_state_dict(run_dir)
        state = serialization.from_state_dict(target, _fill_added_fields(raw, serialization.to_state_dict(target)))
    except Exception as e:  # structure / shape mismatch, or a damaged file
        raise CheckpointError(f"{d}: checkpoint does not match this configuration ({e})") from e
    _check_shapes(target, state, str(d))
    state = state.replace(key=jax.random.wrap_key_data(np.asarray(state.key)))
    return jax.tree.map(lambda x: x, state), meta


# Fields added to the state after checkpoints were written, restored from the template: none of
# them changes what the run does from there (``_fill_added_fields``).
_ADDED_RED_FIELDS = ("team", "hostname_known")
_ADDED_HOST_FIELDS = ("decoy_pids", "decoy_svc_pid", "sus_pids")


def _fill_added_fields(raw: dict, target: dict) -> dict:
    """Checkpoints written before a field was added restore with that field taken from the template:
    * diagnostic fields of ``StepInfo`` (the last step's ``timestep.extras``, which training never
      reads and the next step overwrites);
    * ``RedState.team`` and ``RedState.hostname_known``: every run before them played the
      FiniteStateRedAgent (team 0, the template's), whose decisions never read hostname_known.
    * the PID fields of ``HostState`` (pids.py): the episodes in flight continue with empty
      suspicious-PID lists and no decoy processes, and their older sessions with PID 0 (never on
      a list: Remove cannot kill them until the episode ends); every later episode is exact.
    Anything else missing is still a mismatch."""
    ts, want = raw.get("timestep"), target.get("timestep")
    if isinstance(ts, dict) and isinstance(ts.get("extras"), dict) and isinstance(want, dict):
        extras = dict(ts["extras"])
        for k, v in want.get("extras", {}).items():
            extras.setdefault(k, v)
        raw = {**raw, "timestep": {**ts, "extras": extras}}
    want_env = target.get("env_state")
    for part, fields in (("red", _ADDED_RED_FIELDS), ("hosts", _ADDED_HOST_FIELDS)):
        env = raw.get("env_state")
        if isinstance(env, dict) and isinstance(env.get(part), dict) and isinstance(want_env, dict):
            have = dict(env[part])
            for k in fields:
                if k not in have and k in want_env.get(part, {}):
                    have[k] = want_env[part][k]
            raw = {**raw, "env_state": {**env, part: have}}
    return raw


def _check_shapes(want, got, where: str):
    for (path, a), (_, b) in zip(jax.tree_util.tree_flatten_with_path(want)[0], jax.tree_util.tree_flatten_with_path(got)[0]):
        if np.shape(a) != np.shape(b):
            raise CheckpointError(f"{where}: shape mismatch at {jax.tree_util.keystr(path)}: "
                                  f"checkpoint {np.shape(b)}, expected {np.shape(a)}")


def save_policy(run_dir: str | Path, params, info: dict):
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    _atomic_write(d / "policy.msgpack", serialization.to_bytes(jax.device_get(params)))
    _atomic_write(d / "policy.json", json.dumps({"format": FORMAT, **info}, indent=1).encode())


def load_policy(run_dir: str | Path, template_params, expect: dict | None = None, obs: dict | None = None):
    """Load stacked agent parameters; ``expect`` (e.g. {"algo": ...}) must match policy.json, and
    ``obs`` (:func:`obs_version`) the observation it was trained on."""
    d = Path(run_dir)
    if not (d / "policy.msgpack").exists() or not (d / "policy.json").exists():
        raise CheckpointError(f"{d} is not a policy checkpoint (expected policy.msgpack and policy.json)")
    info = json.loads((d / "policy.json").read_text())
    if info.get("format") != FORMAT:
        raise CheckpointError(f"{d}: unknown policy format {info.get('format')!r} (expected {FORMAT})")
    for k, v in (expect or {}).items():
        if info.get(k) != v:
            raise CheckpointError(f"{d}: policy {k} is {info.get(k)!r}, expected {v!r}")
    _check_obs(d, info, obs)
    target = jax.device_get(template_params)
    try:
        params = serialization.from_bytes(target, (d / "policy.msgpack").read_bytes())
    except Exception as e:
        raise CheckpointError(f"{d}: policy does not match the configuration in config.json ({e})") from e
    _check_shapes(target, params, str(d))
    return params, info


def load_policy_into(run_dir: str | Path, template_params, expect: dict | None = None, obs: dict | None = None):
    """:func:`load_policy` for fine-tuning: the parameters of ``run_dir`` placed into the structure
    of ``template_params`` (a new configuration's initialisation), where parameters that the saved
    networks lack (e.g. a head that configuration adds) keep the template's values. Returns
    ``(params, info, added)`` with ``added`` the paths taken from the template; a saved parameter
    the template lacks, or a shape that differs, is a mismatch."""
    d = Path(run_dir)
    if not (d / "policy.msgpack").exists() or not (d / "policy.json").exists():
        raise CheckpointError(f"{d} is not a policy checkpoint (expected policy.msgpack and policy.json)")
    info = json.loads((d / "policy.json").read_text())
    for k, v in (expect or {}).items():
        if info.get(k) != v:
            raise CheckpointError(f"{d}: policy {k} is {info.get(k)!r}, expected {v!r}")
    _check_obs(d, info, obs)
    target = jax.device_get(template_params)
    added: list[str] = []

    def merge(saved, want, path):
        if not isinstance(want, dict):
            return saved
        if not isinstance(saved, dict):
            raise CheckpointError(f"{d}: parameter {path or '/'} has another structure than this configuration's")
        extra = sorted(set(saved) - set(want))
        if extra:
            raise CheckpointError(f"{d}: parameters {[f'{path}/{k}' for k in extra]} are not in this configuration")
        out = {}
        for k, v in want.items():
            if k in saved:
                out[k] = merge(saved[k], v, f"{path}/{k}")
            else:
                added.append(f"{path}/{k}")
                out[k] = v
        return out

    raw = serialization.msgpack_restore((d / "policy.msgpack").read_bytes())
    params = serialization.from_state_dict(target, merge(raw, serialization.to_state_dict(target), ""))
    _check_shapes(target, params, str(d))
    return params, info, added
