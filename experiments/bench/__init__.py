"""Benchmarks: how fast the simulator and the agent run, and a guard that says when a change slowed them.

* ``python -m experiments.bench.env``: env-steps per second of the JAX simulator by batch size
  (BENCHMARKS.md's first table).
* ``python -m experiments.bench.agent``: the agent's costs, from one search call to a training update.
* ``python -m experiments.bench.guard``: is a revision slower than another (or the committed
  baseline)? Paired rounds, a verdict with its interval (``make bench-guard``).

``common`` holds what they share (timing, machine description).
"""
