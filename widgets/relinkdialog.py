"""The dialog shown when a project refers to files that are not where it says (moved or renamed):
it lists each missing file, lets the user locate it, or go on without it where the project can
work without one (the video, a lip-track file, a landmark file); the mesh is required.

Holds no model: :attr:`choices` is the result (``{key: Path | None}``, None = go on without).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QFileDialog,
    QGridLayout,
    QLabel,
    QPushButton,
    QVBoxLayout,
)


@dataclass
class MissingFile:
    """One reference of a project that does not exist: ``key`` names the field ("mesh", "video",
    "landmarks", "lip_track"), ``label`` is shown, ``stored`` is the path the project gives,
    ``required``: the project cannot be opened without it, ``filter`` for the file dialog."""

    key: str
    label: str
    stored: Path
    required: bool = False
    filter: str = "All files (*)"
    suggestion: Path | None = None


def find_moved(stored: Path, folders: list[Path]) -> Path | None:
    """A file with the same name in one of ``folders`` or their direct subfolders, or None."""
    name = Path(stored).name
    for folder in folders:
        if folder is None or not Path(folder).is_dir():
            continue
        cand = Path(folder) / name
        if cand.is_file():
            return cand
        try:
            for sub in sorted(Path(folder).iterdir()):
                if sub.is_dir() and (sub / name).is_file():
                    return sub / name
        except OSError:
            continue
    return None


class RelinkDialog(QDialog):
    """Locate the missing files of ``project_name`` (see module docstring)."""

    def __init__(self, project_name: str, missing: list[MissingFile], parent=None):
        super().__init__(parent)
        self.setWindowTitle("Files not found")
        self.missing = list(missing)
        self.choices: dict[str, Path | None] = {m.key: m.suggestion for m in self.missing}
        lay = QVBoxLayout(self)
        head = QLabel(
            f"<b>{project_name}</b> refers to files that are not there any more "
            "(moved or renamed). Locate them, or open the project without the optional "
            "ones: its muscles, keys and events are kept; saving then drops the "
            "reference to a file left out."
        )
        head.setWordWrap(True)
        lay.addWidget(head)
        grid = QGridLayout()
        self.status: dict[str, QLabel] = {}
        self.buttons: dict[str, QPushButton] = {}
        for r, m in enumerate(self.missing):
            name = QLabel(f"<b>{m.label}</b>{' (required)' if m.required else ''}")
            where = QLabel(str(m.stored))
            where.setTextInteractionFlags(Qt.TextSelectableByMouse)
            where.setWordWrap(True)
            st = QLabel()
            st.setWordWrap(True)
            btn = QPushButton(f"Locate {m.label.lower()}…")
            btn.clicked.connect(lambda _=False, k=m.key: self._browse(k))
            grid.addWidget(name, 2 * r, 0)
            grid.addWidget(where, 2 * r, 1)
            grid.addWidget(btn, 2 * r, 2)
            grid.addWidget(st, 2 * r + 1, 1, 1, 2)
            self.status[m.key] = st
            self.buttons[m.key] = btn
        grid.setColumnStretch(1, 1)
        lay.addLayout(grid)
        self.box = QDialogButtonBox()
        self.btn_open = self.box.addButton("&Open", QDialogButtonBox.AcceptRole)
        self.btn_cancel = self.box.addButton(QDialogButtonBox.Cancel)
        self.box.accepted.connect(self.accept)
        self.box.rejected.connect(self.reject)
        lay.addWidget(self.box)
        self.resize(720, self.sizeHint().height())
        self._refresh()

    def _browse(self, key: str) -> None:
        m = next(x for x in self.missing if x.key == key)
        start = str(self.choices.get(key) or m.stored.parent)
        path, _ = QFileDialog.getOpenFileName(
            self, f"Locate {m.label.lower()} ({m.stored.name})", start, m.filter
        )
        if path:
            self.locate(key, path)

    def locate(self, key: str, path) -> None:
        """Use ``path`` for the missing file ``key`` (None: go on without it)."""
        self.choices[key] = None if path is None else Path(path)
        self._refresh()

    def _refresh(self) -> None:
        ok = True
        for m in self.missing:
            p = self.choices.get(m.key)
            st = self.status[m.key]
            if p is not None and Path(p).is_file():
                found = " (found with the same name)" if p == m.suggestion else ""
                st.setText(f"<span style='color:#3a3'>✓ use {p}{found}</span>")
            elif m.required:
                st.setText("<span style='color:#c33'>✗ needed to open the project</span>")
                ok = False
            else:
                st.setText("<span style='color:#b80'>– the project opens without it</span>")
        self.btn_open.setEnabled(ok)
        self.btn_open.setText(
            "&Open"
            if all(self.choices.get(m.key) for m in self.missing)
            else "&Open without the missing files"
        )
