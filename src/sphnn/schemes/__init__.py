"""Numerical schemes for SPHS, one module per family (SPEC §2)."""

from .base import AbstractScheme
from .explicit import EulerMaruyama, Heun, Milstein

SCHEMES: dict[str, type[AbstractScheme]] = {
    cls.name: cls for cls in (EulerMaruyama, Heun, Milstein)
}


def get_scheme(scheme: str | AbstractScheme) -> AbstractScheme:
    """A scheme object from its name (or the object itself)."""
    if isinstance(scheme, AbstractScheme):
        return scheme
    if scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {scheme!r}; expected one of {sorted(SCHEMES)}")
    return SCHEMES[scheme]()


__all__ = ["AbstractScheme", "EulerMaruyama", "Heun", "Milstein", "SCHEMES", "get_scheme"]
