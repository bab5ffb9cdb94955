"""One registry of names: models, losses, schemes and model parts.

The API and the command line read the same tables: ``sphnn train --model``,
``--loss`` and ``--scheme`` offer the canonical names listed here (their
``--help`` is built from them), checkpoints find their model class here, and
the models turn their option strings into parts here.

Each table maps a canonical name to an object; older spellings (the class
names ``"PHNN"``, ``"StochasticPHNN"``, the package name ``"sphnn"``, …) are
accepted as aliases, and deprecated ones are mapped with a warning. Iterating
a table gives the canonical names only.

    >>> from sphnn.nn.registry import MODELS, LOSSES
    >>> MODELS["stochastic-phnn"] is MODELS["StochasticPHNN"]
    True
    >>> LOSSES.canonical("drift-diffusion")
    'dd'

Entries are given as ``"module:attribute"`` paths and imported when first
looked up, so that this module imports nothing of the package (the models
import it for their parts without an import cycle).
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Entry:
    """One name: the object's ``"module:attribute"`` path and a line of help."""

    target: str
    help: str = ""
    aliases: tuple[str, ...] = ()
    deprecated: tuple[str, ...] = ()


class Registry(Mapping):
    """Canonical names → objects, with aliases (see the module docstring)."""

    def __init__(self, kind: str, entries: dict[str, Entry]):
        self.kind = kind
        self._entries = dict(entries)
        self._alias: dict[str, str] = {}
        self._deprecated: dict[str, str] = {}
        self._cache: dict[str, object] = {}
        for name, entry in self._entries.items():
            self._index(name, entry)

    def _index(self, name: str, entry: Entry) -> None:
        for a in entry.aliases:
            self._alias[a] = name
        for a in entry.deprecated:
            self._deprecated[a] = name

    def register(self, name: str, target: str | object, *, help: str = "",
                 aliases: tuple[str, ...] = ()) -> None:
        """Add ``name`` (a ``"module:attribute"`` path or the object itself)."""
        entry = Entry(target if isinstance(target, str) else "", help, tuple(aliases))
        self._entries[name] = entry
        self._index(name, entry)
        if not isinstance(target, str):
            self._cache[name] = target

    def canonical(self, name: str, *, warn: bool = True) -> str:
        """The canonical spelling of ``name``; a ``ValueError`` naming the
        choices for an unknown one."""
        if name in self._entries:
            return name
        if name in self._alias:
            return self._alias[name]
        if name in self._deprecated:
            new = self._deprecated[name]
            if warn:
                warnings.warn(f"{self.kind} {name!r} is deprecated; use {new!r}",
                              DeprecationWarning, stacklevel=3)
            return new
        raise ValueError(f"unknown {self.kind} {name!r}; expected one of {self.names()}")

    def names(self) -> list[str]:
        """The canonical names, in registration order."""
        return list(self._entries)

    def help(self, names=None, *, describe: bool = False) -> str:
        """``"a, b or c"`` over ``names`` (default: all), each with its line of
        help when ``describe``: what ``--help`` lists."""
        names = self.names() if names is None else [self.canonical(n) for n in names]
        items = [f"{n} ({self._entries[n].help})" if describe and self._entries[n].help else n
                 for n in names]
        return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " or " + items[-1]

    def __getitem__(self, name: str):
        try:
            key = self.canonical(name)
        except ValueError:
            raise KeyError(name) from None
        if key not in self._cache:
            module, _, attr = self._entries[key].target.partition(":")
            self._cache[key] = getattr(importlib.import_module(module), attr)
        return self._cache[key]

    def get(self, name, default=None):
        return self[name] if name in self else default

    def __contains__(self, name) -> bool:
        return isinstance(name, str) and (name in self._entries or name in self._alias
                                          or name in self._deprecated)

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {self.names()})"


_M = "sphnn.nn.models"
MODELS = Registry("model", {
    "phnn": Entry(f"{_M}:PHNN", "Desai et al.'s port-Hamiltonian network", ("PHNN",)),
    "stochastic-phnn": Entry(f"{_M}:StochasticPHNN", "learned H, R, Σ (and J, G)",
                             ("StochasticPHNN", "stochastic_phnn"), ("sphnn",)),
    "mlp": Entry(f"{_M}:MLPField", "a black-box MLP vector field", ("MLPField",)),
    "hnn": Entry(f"{_M}:HNN", "Greydanus et al.'s Hamiltonian network", ("HNN",)),
    "ported-phnn": Entry("sphnn.nn.ported:PortedPHNN", "a part with an input port",
                         ("PortedPHNN",)),
    "network": Entry("sphnn.nn.ported:NetworkModel", "one weight-tied part in a network",
                     ("NetworkModel",)),
    "noisy-phnn": Entry(f"{_M}:NoisyPHNN", "the PHNN with a learned constant noise",
                        ("NoisyPHNN", "FreePHNNSDE")),
})
"""Model names → classes (aliases: the class names, used by checkpoints)."""

#: The models ``sphnn train --model`` builds from data alone.
TRAINABLE_MODELS = ("phnn", "stochastic-phnn", "mlp", "hnn")
STOCHASTIC_MODELS = ("stochastic-phnn",)

_L = "sphnn.nn.losses"
LOSSES = Registry("loss", {
    "qp": Entry(f"{_L}:qp_loss_factory", "vector-field loss L_qp", ("vf", "L_qp")),
    "dd": Entry(f"{_L}:drift_diffusion_loss", "drift-diffusion loss L_DD",
                ("drift-diffusion", "drift_diffusion", "L_DD")),
    "ver": Entry(f"{_L}:ver_loss", "vector field + energy + rollout L_VER", ("L_VER",)),
    "rk4": Entry(f"{_L}:rk4_loss_factory", "one RK4 step matched to the next state"),
    "nll": Entry(f"{_L}:gaussian_nll_loss", "Gaussian one-step likelihood",
                 ("gaussian-nll", "gaussian_nll")),
    "rollout": Entry(f"{_L}:rollout_loss", "training by simulation through sphnn.solve"),
    "ekf": Entry("sphnn.nn.likelihood:ekf_likelihood", "local-linearisation transition likelihood"),
    "split": Entry("sphnn.nn.splitting:splitting_likelihood",
                   "Strang-splitting transition likelihood"),
    "kalman": Entry("sphnn.nn.likelihood:kalman_filter_loss", "Kalman-filter likelihood"),
    "transition": Entry("sphnn.nn.ported:transition_loss", "RK4 transition loss with inputs"),
})
"""Loss names → factories: ``LOSSES[name](**options)`` is a [`Loss`][sphnn.nn.Loss]."""


#: The losses ``sphnn train --loss`` offers.
TRAIN_LOSSES = ("qp", "dd", "ver", "rk4", "nll", "rollout", "ekf", "split")


class _Schemes(Mapping):
    """Scheme names → classes: `sphnn.schemes.SCHEMES` (read when used)."""

    kind = "scheme"

    def _table(self):
        from ..schemes import SCHEMES

        return SCHEMES

    def canonical(self, name: str, **_) -> str:
        if name not in self._table():
            raise ValueError(f"unknown scheme {name!r}; expected one of {self.names()}")
        return name

    def names(self) -> list[str]:
        return sorted(self._table())

    def help(self, **_) -> str:
        return ", ".join(self.names())

    def __getitem__(self, name):
        return self._table()[name]

    def __iter__(self):
        return iter(self.names())

    def __len__(self):
        return len(self._table())


SCHEMES = _Schemes()

_P = "sphnn.nn.parts"
PARTS: dict[str, Registry] = {
    "structure": Registry("structure J", {
        "canonical": Entry(f"{_P}:canonical_structure", "J = [[0, I], [−I, 0]]"),
        "learned": Entry(f"{_P}:learned_structure", "J = A − Aᵀ learned"),
    }),
    "dissipation": Registry("damping", {
        "constant": Entry(f"{_P}:constant_dissipation", "R = LLᵀ constant"),
        "state": Entry(f"{_P}:state_dissipation", "R(x) = L(x)L(x)ᵀ"),
    }),
    "damping": Registry("damping", {
        "dissipative": Entry(f"{_P}:negative_damping", "N = −LLᵀ"),
        "free": Entry(f"{_P}:free_damping", "N unconstrained"),
    }),
    "noise": Registry("diffusion", {
        "diagonal": Entry(f"{_P}:diagonal_noise", "Σ diagonal (n noises)"),
        "full": Entry(f"{_P}:full_noise", "Σ a full n × noise_dim matrix"),
    }),
}
"""Part names → part constructors, by family (what the models' option strings mean)."""


def part(family: str, name: str, *args, **kwargs):
    """The part ``name`` of ``family`` (``"dissipation"``, ``"noise"``, …) built
    with ``args``/``kwargs``; a ``ValueError`` naming the choices otherwise."""
    table = PARTS[family]
    if not isinstance(name, str) or name not in table:
        raise ValueError(f"{table.kind} must be one of {table.names()}, got {name!r}")
    return table[name](*args, **kwargs)


def model_class(name: str):
    """The model class called ``name`` (canonical, alias or class name)."""
    return MODELS[MODELS.canonical(name)]


def loss(name: str, **options):
    """``LOSSES[name](**options)``: the loss ``name`` with its options."""
    return LOSSES[LOSSES.canonical(name)](**options)


__all__ = ["LOSSES", "MODELS", "PARTS", "SCHEMES", "STOCHASTIC_MODELS", "TRAINABLE_MODELS",
           "TRAIN_LOSSES", "Entry", "Registry", "loss", "model_class", "part"]
