"""FACS action units and expressions as muscle activations (data in resources/facs.json).

File format ``{"format": "nurbsface-facs", "version": 1, "aus": {"12": {"name": ...,
"muscles": {"zygomaticus_major_*": 0.9}}, ...}, "expressions": {"happiness": {"aus": {"6": 1,
"12": 1}, "muscles": {...}}}}``. A muscle name ending in ``_*`` means both sides (``_l``, ``_r``).
An AU at intensity i in [0, 1] contributes ``i * a`` to each of its muscles; contributions to one
muscle combine as ``1 - prod(1 - a_k)`` (a saturating "or": stays in [0, 1], equals a single
contribution when alone). Expressions follow the EMFACS prototypes (Friesen & Ekman 1983) for
the six basic emotions; AU 5 (upper lid raiser) is not modelled by the muscle set and is left
out (noted in each expression's ``doc``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .jsonio import Reader, check_header, read_json

__all__ = [
    "FORMAT",
    "VERSION",
    "ActionUnit",
    "Expression",
    "FacsTable",
    "load_facs",
    "EXPRESSION_NAMES",
    "combine",
]

FORMAT = "nurbsface-facs"
VERSION = 1
#: the eight expressions of the built-in table, in display order
EXPRESSION_NAMES = (
    "happiness",
    "sadness",
    "surprise",
    "fear",
    "anger",
    "disgust",
    "bite lip",
    "close mouth",
)


@dataclass
class ActionUnit:
    number: str
    name: str
    muscles: dict[str, float]


@dataclass
class Expression:
    name: str
    aus: dict[str, float]
    muscles: dict[str, float] = field(default_factory=dict)
    doc: str = ""


def combine(values) -> float:
    """Saturating sum ``1 - prod(1 - a)`` of activations in [0, 1]."""
    p = 1.0
    for a in values:
        p *= 1.0 - a
    return 1.0 - p


def _act(r: Reader, v, fld: str) -> float:
    return r.number(v, fld, lo=0.0, hi=1.0)


class FacsTable:
    """AU and expression tables; map them to activations of a concrete muscle set."""

    def __init__(self, aus: dict[str, ActionUnit], expressions: dict[str, Expression]):
        self.aus = aus
        self.expressions = expressions

    # -- (de)serialisation
    #: the fields of an AU record and of an expression record (the file's top level is opaque:
    #: ``format``, ``version``, ``doc``, ``aus``, ``expressions``)
    AU_FIELDS = ("name", "muscles", "doc")
    EXPRESSION_FIELDS = ("aus", "muscles", "doc")

    @classmethod
    def from_dict(cls, d, source="facs") -> FacsTable:
        check_header(d, source, FORMAT, VERSION, "FACS table")
        r = Reader(source)
        aus_d = r.obj(d.get("aus"), "aus", opaque=True)
        if not aus_d:
            r.fail("aus", "must be an object {AU number: {...}}")
        aus = {}
        for k, a in aus_d.items():
            f = f"aus.{k}"
            a = r.obj(a, f, required=("muscles",), optional=cls.AU_FIELDS)
            ms = {
                str(m): _act(r, v, f"{f}.muscles.{m}")
                for m, v in r.obj(a["muscles"], f"{f}.muscles", opaque=True).items()
            }
            aus[str(k)] = ActionUnit(
                str(k), r.string(a.get("name", ""), f"{f}.name", allow_empty=True), ms
            )
        exprs = {}
        for name, e in r.obj(d.get("expressions", {}), "expressions", opaque=True).items():
            f = f"expressions.{name}"
            e = r.obj(e, f, optional=cls.EXPRESSION_FIELDS)
            au = {}
            for k, v in r.obj(e.get("aus", {}), f"{f}.aus", opaque=True).items():
                if str(k) not in aus:
                    r.fail(f"{f}.aus", f"unknown AU {k!r}")
                au[str(k)] = _act(r, v, f"{f}.aus.{k}")
            ms = {
                str(m): _act(r, v, f"{f}.muscles.{m}")
                for m, v in r.obj(e.get("muscles", {}), f"{f}.muscles", opaque=True).items()
            }
            exprs[str(name)] = Expression(
                str(name), au, ms, r.string(e.get("doc", ""), f"{f}.doc", allow_empty=True)
            )
        return cls(aus, exprs)

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "aus": {k: {"name": a.name, "muscles": dict(a.muscles)} for k, a in self.aus.items()},
            "expressions": {
                k: {"aus": dict(e.aus), "muscles": dict(e.muscles), "doc": e.doc}
                for k, e in self.expressions.items()
            },
        }

    # -- mapping
    @staticmethod
    def _expand(name: str, known) -> list[str]:
        if name.endswith("_*"):
            base = name[:-1]
            out = [base + s for s in ("l", "r") if base + s in known]
        else:
            out = [name] if name in known else []
        if not out:
            raise ValueError(f"the muscle set has no muscle {name!r}")
        return out

    def activations(
        self, aus: dict | None = None, muscles: dict | None = None, known=None
    ) -> dict[str, float]:
        """Muscle activations of AUs ``{AU: intensity}`` plus direct ``{muscle: activation}``.

        known : the muscle names of the target set (needed to expand ``_*``); a name the set does
        not have is a ValueError.
        """
        known = set(known or ())
        parts: dict[str, list[float]] = {}
        for k, i in (aus or {}).items():
            key = str(k).upper().lstrip("AU") if isinstance(k, str) else str(k)
            if key not in self.aus:
                raise ValueError(f"unknown action unit {k!r}; known: {', '.join(self.aus)}")
            i = float(i)
            if not 0.0 <= i <= 1.0:
                raise ValueError(f"AU {k} intensity must be in [0, 1], got {i}")
            for m, a in self.aus[key].muscles.items():
                for n in self._expand(m, known):
                    parts.setdefault(n, []).append(i * a)
        for m, a in (muscles or {}).items():
            for n in self._expand(m, known):
                parts.setdefault(n, []).append(float(a))
        return {n: combine(v) for n, v in parts.items()}

    def pairs(self, known) -> dict[str, list[tuple[str, float]]]:
        """``{au: [(muscle, a), ...]}`` with ``_*`` expanded over ``known``; muscles the set lacks
        are left out (an imported head's partial set)."""
        known = set(known)
        out: dict[str, list[tuple[str, float]]] = {}
        for au, unit in self.aus.items():
            pairs = []
            for m, a in unit.muscles.items():
                try:
                    pairs += [(n, float(a)) for n in self._expand(m, known)]
                except ValueError:
                    continue
            out[au] = pairs
        return out

    def expression_muscles(self, name: str, known) -> dict[str, float]:
        """The direct muscle activations of expression ``name`` over ``known`` (``_*`` expanded;
        muscles the set lacks are left out)."""
        out = {}
        for m, a in self.expressions[name].muscles.items():
            try:
                out.update({n: float(a) for n in self._expand(m, set(known))})
            except ValueError:
                continue
        return out

    def au_map(self, known):
        """The timeline's ``au_to_muscles`` for a muscle set: ``{au: (n,) array}`` ->
        ``{muscle: (n,) array}``, elementwise the saturating combination ``1 - prod(1 - i a)``
        of :meth:`activations` (vectorised over time); AUs and muscles outside the table or the
        set contribute nothing."""
        pairs = self.pairs(known)

        def au_to_muscles(au_values):
            keep: dict[str, np.ndarray] = {}
            for au, val in au_values.items():
                for m, a in pairs.get(str(au).upper().removeprefix("AU"), ()):
                    v = np.clip(np.asarray(val, dtype=float) * a, 0.0, 1.0)
                    keep[m] = keep.get(m, 1.0) * (1.0 - v)
            return {m: 1.0 - k for m, k in keep.items()}

        return au_to_muscles

    def expression(self, name: str, known, intensity: float = 1.0) -> dict[str, float]:
        """Activations of a named expression (``ValueError`` for an unknown name)."""
        if name not in self.expressions:
            raise ValueError(f"unknown expression {name!r}; known: {', '.join(self.expressions)}")
        if not 0.0 <= intensity <= 1.0:
            raise ValueError(f"intensity must be in [0, 1], got {intensity}")
        e = self.expressions[name]
        return self.activations(
            {k: v * intensity for k, v in e.aus.items()},
            {k: v * intensity for k, v in e.muscles.items()},
            known,
        )


def load_facs(path=None) -> FacsTable:
    """Read a FACS table (default: the built-in resources/facs.json)."""
    if path is None:
        from nurbsface.resources import resource_path

        path = resource_path("facs.json")
    path = Path(path)
    return FacsTable.from_dict(read_json(path, "FACS table"), path)
