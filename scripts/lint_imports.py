"""Check the layer contracts of pyproject.toml ([tool.importlinter]) with import-linter.

    python scripts/lint_imports.py [lint-imports options]

import-linter (grimp) finds a package's modules by walking the folder of its top-level package,
but nurbsface is installed through a setuptools ``package-dir`` mapping (``nurbsface.core`` is
the folder ``core/``, ``nurbsface.app`` is ``app/``, ...), which a folder walk cannot see. So this
script copies the Python files into a temporary tree with the installed layout
(``nurbsface/core/...``) and runs ``lint-imports`` there against this project's pyproject.toml.
Module names in its report are the installed ones (``nurbsface.core.render`` is core/render.py).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def package_dirs() -> dict[str, str]:
    """``{package: folder}`` from ``[tool.setuptools] package-dir`` of pyproject.toml."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    with open(ROOT / "pyproject.toml", "rb") as f:
        cfg = tomllib.load(f)
    return dict(cfg["tool"]["setuptools"]["package-dir"])


def stage(dest: Path) -> None:
    """Copy every package's ``*.py`` files to ``dest/<package as a path>``."""
    for package, folder in package_dirs().items():
        target = dest.joinpath(*package.split("."))
        target.mkdir(parents=True, exist_ok=True)
        for src in (ROOT / folder).glob("*.py"):
            shutil.copy2(src, target / src.name)


def main(argv: list[str]) -> int:
    with tempfile.TemporaryDirectory(prefix="nurbsface-lint-imports-") as tmp:
        stage(Path(tmp))
        code = ("import sys; from importlinter.cli import lint_imports_command; "
                "sys.argv = ['lint-imports'] + sys.argv[1:]; lint_imports_command()")
        cmd = [sys.executable, "-c", code, str(ROOT / "pyproject.toml"), "--no-cache",
               *argv]
        # cwd = the staged tree: lint-imports puts it first on sys.path, before the editable
        # install's finder, so ``nurbsface`` is the staged copy
        return subprocess.call(cmd, cwd=tmp)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
