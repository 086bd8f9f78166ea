"""Figures measured on the original CybORG CC4, for calibration (packaged summary).

``data/reference_summary.json`` is a compact extract of ``../shared/cc4/reference.json``
(100 Sleep and 83 Random episodes of the original with the official evaluation setup). Its
'random' policy draws uniformly over *all* action indices of each agent (unmasked); our
``random_unmasked`` policy is the like-for-like counterpart, ``random`` the masked variant.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

from acdzero_jax.envs.cc4 import constants as C

PATH = Path(__file__).with_name("data") / "reference_summary.json"
# Which reference policy each of our reference policies is compared with.
REFERENCE_OF = {"sleep": "sleep", "random": "random", "random_unmasked": "random"}


@lru_cache(maxsize=4)
def load(path: str | None = None) -> dict:
    p = Path(path) if path else PATH
    if not p.exists():
        raise FileNotFoundError(f"CC4 reference figures not found at {p}")
    data = json.loads(p.read_text())
    if "policies" in data and "sleep" in data["policies"]:
        return data
    raise ValueError(f"{p} is not a CC4 reference file (no policies.sleep entry)")


def policy_reference(policy: str, path: str | None = None) -> dict:
    if policy not in REFERENCE_OF:
        raise ValueError(f"no reference for policy {policy!r}; known: {sorted(REFERENCE_OF)}")
    return load(path)["policies"][REFERENCE_OF[policy]]


def type_zone_key(type_index: int, subnet: int) -> str:
    return f"{C.REWARD_TYPES[type_index]}|{C.SUBNET_NAMES[subnet]}"
