"""Results: a run's signals by name, saved as .npz (keyed by signal name) or CSV and loaded back."""
from .result import FORMAT, Result, ResultFileError

__all__ = ["FORMAT", "Result", "ResultFileError"]
