from .submission import Submission  # noqa: F401  (CybORG's evaluation imports `from submission import Submission`)
