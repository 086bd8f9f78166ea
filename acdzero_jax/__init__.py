"""acdzero-jax: ACDZero agents and a JAX-native CAGE Challenge 4 simulator."""
__version__ = "0.1.0"
