"""Training: fused PPO + distillation + value (``ppo``) and the DQN baseline (``dqn``), each a
:class:`~acdzero_jax.training.trainer.Trainer`; data parallelism for both (``parallel``)."""
from __future__ import annotations


def make_trainer(config, networks=None, env=None):
    """The trainer of ``config.algo``: DQN's for ``dqn_flat``, ``ppo.make_train``'s otherwise."""
    from acdzero_jax.training.dqn import make_dqn_train
    from acdzero_jax.training.ppo import make_train

    if config.algo == "dqn_flat":
        if networks is not None:
            raise ValueError("dqn_flat trains its own Q-network; networks= applies to the actor-critic algos")
        return make_dqn_train(config, env)
    return make_train(config, networks, env)
