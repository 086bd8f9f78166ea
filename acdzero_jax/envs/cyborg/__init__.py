"""The original CybORG CC4 as an engine: the blue agents' view of it and its action intake (``bridge``)."""
