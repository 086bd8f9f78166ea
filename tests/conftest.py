"""Shared test setup: compiler flags, persistent JAX compilation cache (acdzero_jax.runtime), a watchdog.

Compiler flags (unless ``XLA_FLAGS`` is already set): the suite is compile-bound (most tests run a
program once or twice), so XLA's CPU backend compiles with LLVM optimisation level 0
(``--xla_backend_optimization_level=0``): the default suite ran 1,018 s with the default level and
678 s with level 0 on the 2-core reference machine (cold cache, 2026-12-16). It changes how fast the
generated code runs, not what it computes; benchmarks and training never set it.

The watchdog: a test that runs longer than ``ACDZERO_TEST_TIMEOUT`` seconds (default 900; ``0`` turns it
off) makes the process print every thread's traceback (the test's own frame among them) to the terminal
and exit with status 1, so a hang fails the run at once, showing where, instead of silently using up
CI's time limit. Built on the standard library's ``faulthandler``, whose timer thread fires even while
a compile holds the interpreter. Under pytest-xdist (``make test`` runs two workers) the watchdog
ends that worker: xdist reports the test as failed ("worker crashed") and the run exits with status 1.
"""
import faulthandler
import os

import pytest

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true --xla_backend_optimization_level=0")

from acdzero_jax.runtime import enable_compilation_cache  # noqa: E402

enable_compilation_cache()

TEST_TIMEOUT_S = float(os.environ.get("ACDZERO_TEST_TIMEOUT", "900"))
_terminal_stderr = None  # a copy of the real stderr, taken while pytest's capture is not active


def pytest_configure(config):
    global _terminal_stderr
    _terminal_stderr = os.fdopen(os.dup(2), "w")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if TEST_TIMEOUT_S > 0:
        faulthandler.dump_traceback_later(TEST_TIMEOUT_S, exit=True, file=_terminal_stderr)
    try:
        yield
    finally:
        if TEST_TIMEOUT_S > 0:
            faulthandler.cancel_dump_traceback_later()
