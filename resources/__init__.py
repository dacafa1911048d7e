"""Built-in data made by this project: the default head, the muscle template, FACS tables."""

from pathlib import Path

RESOURCES = Path(__file__).resolve().parent


def resource_path(name: str) -> Path:
    """Absolute path of a file shipped in nurbsface/resources."""
    return RESOURCES / name
