"""JAX-native CAGE Challenge 4 simulator (see ``env.py`` for the API, ``../shared/cc4/spec.md``)."""
from acdzero_jax.envs.cc4 import actions, constants
from acdzero_jax.envs.cc4.env import CC4Env
from acdzero_jax.envs.cc4.state import (
    BlueObservation, CC4Config, CC4State, StepInfo, TimeStep, Topology, phase_of,
)

__all__ = ["CC4Env", "CC4Config", "CC4State", "TimeStep", "StepInfo", "BlueObservation", "Topology",
           "phase_of", "actions", "constants"]
