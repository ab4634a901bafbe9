"""Side constraints of problem (3), one file each: :class:`NoFly`, :class:`MinRate`,
:class:`MaxPathLength` and :class:`EnergyBudget` (``docs/posing.md``).

Each carries its exact check as flown and the forms the formulations consume
(:mod:`.base`). :data:`CONSTRAINTS` is the registry scenario files name them by (``"type"``);
a user's own constraint class is one more entry.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from trajopt.errors import TrajoptError, lookup
from trajopt.problem.constraints.base import Constraint, Verdict
from trajopt.problem.constraints.energy_budget import EnergyBudget
from trajopt.problem.constraints.min_rate import MinRate
from trajopt.problem.constraints.no_fly import NoFly
from trajopt.problem.constraints.path_length import MaxPathLength

__all__ = [
    "CONSTRAINTS",
    "Constraint",
    "EnergyBudget",
    "MaxPathLength",
    "MinRate",
    "NoFly",
    "Verdict",
    "constraint_from_dict",
    "constraints_of",
]

#: Registry of the constraint classes, keyed by their scenario-file ``"type"``.
CONSTRAINTS: dict[str, type[Constraint]] = {
    c.type: c for c in (NoFly, MinRate, MaxPathLength, EnergyBudget)
}


def constraint_from_dict(entry: Mapping[str, Any]) -> Constraint:
    """A constraint from its scenario-file entry ``{"type": ..., field: value, ...}``."""
    if not isinstance(entry, Mapping) or "type" not in entry:
        raise TrajoptError(
            f'a constraint must be an object with a "type" ({", ".join(sorted(CONSTRAINTS))}); '
            f"got {entry!r}"
        )
    cls = lookup(CONSTRAINTS, entry["type"], "constraint type")
    fields = {k: v for k, v in entry.items() if k != "type"}
    if cls is EnergyBudget and "model" in fields:
        from trajopt.motion.energy import RotaryWing

        fields["model"] = RotaryWing.from_dict(fields["model"], "energy_budget model")
    try:
        return cls(**fields)
    except TypeError as exc:
        raise TrajoptError(f"constraint {entry['type']!r}: {exc}") from None


def constraints_of(items: Any) -> tuple[Constraint, ...]:
    """Constraint objects from objects or scenario-file entries (None: none)."""
    if items is None:
        return ()
    if isinstance(items, Constraint | Mapping) or isinstance(items, str):
        items = [items]
    if not isinstance(items, Iterable):
        raise TrajoptError(
            f"constraints must be a list of Constraint objects or {{'type': ...}} entries; "
            f"got {items!r}"
        )
    out = []
    for c in items:
        if isinstance(c, Constraint):
            out.append(c)
        elif isinstance(c, Mapping):
            out.append(constraint_from_dict(c))
        else:
            raise TrajoptError(
                f"constraints must be Constraint objects or {{'type': ...}} entries; got {c!r}"
            )
    return tuple(out)
