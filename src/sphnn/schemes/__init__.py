"""Numerical schemes for SPHS, one module per family."""

from .base import AbstractScheme
from .collocation import Gauss, Gauss1, Gauss2, Gauss3, Midpoint
from .constrained import (
    ConstrainedGauss2,
    ConstrainedGauss3,
    ConstrainedMidpoint,
    constrained_scheme,  # noqa: F401
)
from .discrete_gradient import DiscreteGradient
from .explicit import RK4, EulerMaruyama, Heun, Milstein

SCHEMES: dict[str, type[AbstractScheme]] = {
    cls.name: cls
    for cls in (EulerMaruyama, Heun, Milstein, RK4, Midpoint, Gauss1, Gauss2, Gauss3,
                DiscreteGradient)
}
# the constrained (DAE) counterparts of the collocation schemes
SCHEMES.update({c.name: c for c in (ConstrainedMidpoint, ConstrainedGauss2, ConstrainedGauss3)})


def get_scheme(scheme: str | AbstractScheme) -> AbstractScheme:
    """A scheme object from its name (or the object itself)."""
    if isinstance(scheme, AbstractScheme):
        return scheme
    if scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {scheme!r}; expected one of {sorted(SCHEMES)}")
    return SCHEMES[scheme]()


__all__ = ["AbstractScheme", "DiscreteGradient", "EulerMaruyama", "Gauss", "Gauss1", "Gauss2",
           "Gauss3", "Heun", "Midpoint", "Milstein", "RK4", "SCHEMES", "get_scheme"]
