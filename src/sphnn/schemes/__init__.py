"""Numerical schemes for SPHS, one module per family (SPEC §2)."""

from .base import AbstractScheme
from .collocation import Gauss, Gauss1, Gauss2, Gauss3, Midpoint
from .discrete_gradient import DiscreteGradient
from .explicit import EulerMaruyama, Heun, Milstein

SCHEMES: dict[str, type[AbstractScheme]] = {
    cls.name: cls
    for cls in (EulerMaruyama, Heun, Milstein, Midpoint, Gauss1, Gauss2, Gauss3, DiscreteGradient)
}


def get_scheme(scheme: str | AbstractScheme) -> AbstractScheme:
    """A scheme object from its name (or the object itself)."""
    if isinstance(scheme, AbstractScheme):
        return scheme
    if scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {scheme!r}; expected one of {sorted(SCHEMES)}")
    return SCHEMES[scheme]()


__all__ = ["AbstractScheme", "DiscreteGradient", "EulerMaruyama", "Gauss", "Gauss1", "Gauss2",
           "Gauss3", "Heun", "Midpoint", "Milstein", "SCHEMES", "get_scheme"]
