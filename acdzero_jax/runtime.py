"""Process-level JAX setup shared by the experiments and the tests.

``enable_compilation_cache()`` turns on JAX's persistent compilation cache in a folder outside
the work tree (default ``~/.cache/acdzero_jax/jax``), so repeated runs do not pay compile time
again. Set ``ACDZERO_JAX_CACHE=0`` to turn it off, or ``ACDZERO_JAX_CACHE_DIR`` to move it.
"""
from __future__ import annotations

import os
from pathlib import Path

import jax

DEFAULT_CACHE_DIR = Path.home() / ".cache" / "acdzero_jax" / "jax"


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Enable the persistent compilation cache (idempotent). Returns its folder, or None if off."""
    if os.environ.get("ACDZERO_JAX_CACHE", "1").lower() in ("0", "false", "no", "off"):
        return None
    folder = Path(path or os.environ.get("ACDZERO_JAX_CACHE_DIR") or DEFAULT_CACHE_DIR).expanduser()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
