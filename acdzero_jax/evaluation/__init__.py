"""Evaluation on both engines: the official protocol and the interpretable metrics (``protocol``),
CybORG's episode runner (``cyborg``), episode records, the viewer and statistics."""
