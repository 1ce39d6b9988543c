"""Warning categories."""

__all__ = ["ZihWarning"]


class ZihWarning(UserWarning):
    """Something is legal but probably not what the user wants (e.g. a Schur-stable A)."""
