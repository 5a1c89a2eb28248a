"""Errors of the reduction package (leaves of the promplan exception tree)."""

from __future__ import annotations

from promplan.errors import InvalidInputError

__all__ = ["LatentSizeError"]


class LatentSizeError(InvalidInputError):
    """The requested latent size exceeds what the data or the model allow.

    Attributes
    ----------
    requested : int
        The latent size that was asked for.
    limit : int
        The largest admissible size (the numerical rank of the PCA matrix, or the
        number of weights ``d N_f``, or the number of DoFs ``d``).
    """

    def __init__(self, argument: str, requested: int, limit: int, reason: str) -> None:
        self.requested = requested
        self.limit = limit
        allowed = (f"an integer in [1, {limit}]" if limit >= 1
                   else "none: the limit is 0, no latent size fits")
        super().__init__(argument, f"{allowed} ({reason})", repr(requested))
