"""Location of the built-in assets (objects and hands).

In a wheel the top-level ``assets/`` folder is shipped as ``genusgrasp/assets``; in a
source checkout (editable install, or tests run from the repository) it is the
repository's own ``assets/`` folder. Both are found without touching ``sys.path``.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def assets_dir() -> Path:
    """Return the folder holding ``objects/`` and ``hands/``.

    Raises:
        FileNotFoundError: if neither the packaged nor the checkout assets exist.
    """
    candidates = [_PACKAGE_DIR / "assets", _PACKAGE_DIR.parent.parent / "assets"]
    for candidate in candidates:
        if (candidate / "objects").is_dir() and (candidate / "hands").is_dir():
            return candidate
    raise FileNotFoundError(
        "genusgrasp's built-in assets were not found (looked in "
        + ", ".join(str(c) for c in candidates)
        + "); reinstall the package with `pip install .` from a full checkout."
    )


def cache_dir() -> Path:
    """Return the on-disk cache folder (``$GENUSGRASP_CACHE`` or ``~/.cache/genusgrasp``)."""
    root = os.environ.get("GENUSGRASP_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "genusgrasp"
    path.mkdir(parents=True, exist_ok=True)
    return path
