"""What every trainer returns (``ppo.make_train``, ``dqn.make_dqn_train``): a named :class:`Trainer`."""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import optax


class Trainer(NamedTuple):
    """A trainer's functions (PureJaxRL's ``make_train``, named).

    * ``init(key) -> runner``;
    * ``update(runner) -> (runner, metrics)``: one rollout and its optimisation (jit it once);
    * ``train(key, n_updates=None) -> (runner, metrics)``: a ``lax.scan`` of updates;
    * the parts, for tests and diagnostics (None where a trainer has no such part):
      ``collect(runner) -> (runner, batch, stats)``, ``optimise(params, opt_state, batch, key)``,
      ``loss_fn(params, agent, minibatch)``, ``grad_fn(params, minibatch)``, the ``networks`` and
      the optimiser ``tx`` (its state: ``jax.vmap(tx.init)(params)``).
    """

    config: Any  # the resolved TrainConfig
    init: Callable
    update: Callable
    train: Callable
    tx: optax.GradientTransformation
    networks: Any = None
    collect: Callable | None = None
    optimise: Callable | None = None
    loss_fn: Callable | None = None
    grad_fn: Callable | None = None


def scan_updates(init, update, n_default: int):
    """``train(key, n_updates=None)``: ``lax.scan`` of ``update`` from ``init(key)``."""
    def train(key, n_updates: int | None = None):
        return jax.lax.scan(lambda r, _: update(r), init(key), None, n_updates or n_default)

    return train
