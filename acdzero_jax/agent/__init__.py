"""The agents: networks (``h``, ``g``/``R``, ``f``; the ``AgentNetworks`` contract), the search over
the learned model, and acting (the five decentralised agents, deployment)."""
