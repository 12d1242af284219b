"""Where a figure goes: the image formats, and writing a figure once under the output rule."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["IMAGE_FORMATS", "check_out", "save_figure"]

#: Extensions the figures are written in (by the output file's name).
IMAGE_FORMATS = (".png", ".svg", ".pdf")


def check_out(out: str | os.PathLike[str]) -> Path:
    """``out`` as a path, refused (naming ``--out``) if its format is unknown or it exists."""
    path = Path(out)
    if path.suffix.lower() not in IMAGE_FORMATS:
        raise ValueError(
            f"--out {path}: expected a {', '.join(IMAGE_FORMATS)} file, got {path.suffix!r}"
        )
    if path.exists():
        raise FileExistsError(f"--out {path}: already exists; choose a new file")
    return path


def save_figure(fig: Figure, path: Path) -> None:
    """Publish the figure once (:func:`ontrack.io.claim_output_file`), in its extension's format."""
    from ontrack.io import claim_output_file

    with claim_output_file(path, what=f"--out {path}") as publish:
        publish(lambda f: fig.savefig(f, format=path.suffix.lower().lstrip(".")))
