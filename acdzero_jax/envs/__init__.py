"""Environments: the embedded CC4 simulator (``cc4``) and the optional CybORG adapter."""
