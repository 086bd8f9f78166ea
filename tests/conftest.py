"""Shared test setup: persistent JAX compilation cache (see acdzero_jax.runtime)."""
import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")

from acdzero_jax.runtime import enable_compilation_cache  # noqa: E402

enable_compilation_cache()
