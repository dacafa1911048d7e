"""Run import-linter or mypy on nurbsface as it is installed (``nurbsface.core``, ...).

    python scripts/installed_layout.py lint-imports [lint-imports options]
    python scripts/installed_layout.py mypy [mypy options]

nurbsface is installed through a setuptools ``package-dir`` mapping: ``nurbsface.core`` is the
folder ``core/``, ``nurbsface.app`` is ``app/``, and so on (pyproject.toml). Tools that find
modules by walking folders cannot see that mapping: import-linter (grimp) reports
"Module 'nurbsface.core' does not exist", and mypy run on ``core/`` calls the modules ``core.x``
and cannot resolve ``from ..resources import ...``. So this script mirrors the Python files into
``build/layout/`` with the installed layout (``build/layout/nurbsface/core/x.py``) and runs the
tool there, with this project's pyproject.toml as its configuration:

* ``lint-imports``: the layer contracts of ``[tool.importlinter]`` (docs/architecture.md §1);
  module names in its report are the installed ones (``nurbsface.core.render`` is
  core/render.py).
* ``mypy``: ``mypy -p nurbsface.core`` with ``[tool.mypy]``; file names in its report are
  mapped back to the real files (``core/render.py:12: error: ...``).

The exit code is the tool's.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "build" / "layout"  # build/ is git-ignored


def package_dirs() -> dict[str, str]:
    """``{package: folder}`` from ``[tool.setuptools] package-dir`` of pyproject.toml."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    with open(ROOT / "pyproject.toml", "rb") as f:
        cfg = tomllib.load(f)
    return dict(cfg["tool"]["setuptools"]["package-dir"])


def stage() -> dict[str, str]:
    """Mirror every package's ``*.py`` files into :data:`LAYOUT` (stale files removed, unchanged
    files left alone so mypy's cache stays valid). Returns ``{staged folder/: real folder/}``."""
    back = {}
    wanted: set[Path] = set()
    for package, folder in package_dirs().items():
        target = LAYOUT.joinpath(*package.split("."))
        target.mkdir(parents=True, exist_ok=True)
        back[target.relative_to(LAYOUT).as_posix() + "/"] = folder.rstrip("/") + "/"
        for src in (ROOT / folder).glob("*.py"):
            dst = target / src.name
            wanted.add(dst)
            st = src.stat()
            if (
                not dst.exists()
                or dst.stat().st_mtime_ns != st.st_mtime_ns
                or dst.stat().st_size != st.st_size
            ):
                shutil.copy2(src, dst)
    for old in LAYOUT.rglob("*.py"):
        if old not in wanted:
            old.unlink()
    return back


def _real_paths(line: str, back: dict[str, str]) -> str:
    # longest staged prefix first (nurbsface/core/lips/ before nurbsface/core/)
    for staged in sorted(back, key=len, reverse=True):
        if line.startswith(staged):
            rest = line[len(staged) :]
            if "/" not in rest.split(":", 1)[0]:
                return back[staged] + rest
    return line


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("lint-imports", "mypy"):
        print(
            "usage: python scripts/installed_layout.py {lint-imports|mypy} [options]",
            file=sys.stderr,
        )
        return 2
    tool, rest = argv[0], argv[1:]
    back = stage()
    config = str(ROOT / "pyproject.toml")
    if tool == "lint-imports":
        code = (
            "import sys; from importlinter.cli import lint_imports_command; "
            "sys.argv = ['lint-imports'] + sys.argv[1:]; lint_imports_command()"
        )
        # cwd = the staged tree: lint-imports puts it first on sys.path, ahead of the editable
        # install's finder, so ``nurbsface`` is the staged copy
        return subprocess.call(
            [sys.executable, "-c", code, config, "--no-cache", *rest], cwd=LAYOUT
        )
    cmd = [
        sys.executable,
        "-m",
        "mypy",
        "--config-file",
        config,
        "--cache-dir",
        str(ROOT / ".mypy_cache"),
        *(rest or ["-p", "nurbsface.core"]),
    ]
    proc = subprocess.Popen(cmd, cwd=LAYOUT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        sys.stdout.write(_real_paths(line, back))
    return proc.wait()


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
