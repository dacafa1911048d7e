"""The FACS table (core/facs.py) as the editor's AU panel shows it, for the current muscle set."""

from __future__ import annotations

from nurbsface.core.errors import NurbsfaceError
from nurbsface.core.facs import load_facs


class FacsView:
    """Slider rows, expression names and the timeline's ``au_to_muscles`` (the core
    :meth:`~nurbsface.core.facs.FacsTable.au_map`) for the muscle names of the current set."""

    def __init__(self, table=None):
        self.table = table if table is not None else load_facs()
        self.known: list[str] = []
        self._pairs: dict[str, list[tuple[str, float]]] = {}
        self.au_to_muscles = self.table.au_map(())

    def set_muscles(self, names) -> None:
        """Bind to the muscle names of the current set (``_*`` expands to both sides)."""
        self.known = list(names)
        self._pairs = self.table.pairs(self.known)
        self.au_to_muscles = self.table.au_map(self.known)

    def au_ids(self) -> list[str]:
        return list(self.table.aus)

    def au_rows(self) -> list[tuple[str, str, str]]:
        """(au id, slider label, description)."""
        out = []
        for au, unit in self.table.aus.items():
            musc = (
                ", ".join(sorted({m for m, _ in self._pairs.get(au, [])}))
                or "no muscle in this set"
            )
            out.append((au, f"AU{au} {unit.name}", f"AU{au} {unit.name}: {musc}"))
        return out

    def expressions(self) -> list[str]:
        return list(self.table.expressions)

    def expression(self, name: str) -> dict[str, float]:
        """AU intensities of an expression."""
        if name not in self.table.expressions:
            raise NurbsfaceError(f"unknown expression {name!r}")
        return dict(self.table.expressions[name].aus)

    def expression_muscles(self, name: str) -> dict[str, float]:
        """Direct muscle activations of an expression (names expanded for this set)."""
        return self.table.expression_muscles(name, self.known)
