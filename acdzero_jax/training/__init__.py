"""Training: fused PPO + distillation + value (``ppo``) and the DQN baseline (``dqn``)."""
