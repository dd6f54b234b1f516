"""Result files of the evaluation commands (stage: output), written atomically.

Every JSON / Markdown result goes through :func:`zerograsp_env.cache.atomic_write_bytes`, so a
reader (or a run that reuses a result) sees the old file or the whole new one, never half of
one, even when two runs write the same path.
"""

from __future__ import annotations

import json
from pathlib import Path

from zerograsp_env.cache import atomic_write_bytes

__all__ = ["write_figure", "write_json", "write_text"]


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically, creating the folder; returns the path."""
    path = Path(path)
    atomic_write_bytes(path, text.encode("utf-8"))
    return path


def write_figure(path: str | Path, fig, dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG to ``path`` atomically and close it; returns the path."""
    import io

    import matplotlib.pyplot as plt

    png = io.BytesIO()
    try:
        fig.savefig(png, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    path = Path(path)
    atomic_write_bytes(path, png.getvalue())
    return path


def write_json(path: str | Path, value, indent: int = 2) -> Path:
    """Write ``value`` as JSON to ``path`` atomically, creating the folder; returns the path."""
    return write_text(path, json.dumps(value, indent=indent))
