"""The files of a run beyond the meshes and maps of ``dmap.io``: ``garment.glb``, ``pattern.json``,
``pattern.svg`` and ``summary.png`` (``docs/outputs.md`` describes every output file).

:func:`write_outputs` writes them into a folder; ``dmap.io.write_reconstruction`` calls it inside
its atomic write.
"""

from __future__ import annotations

from pathlib import Path

from dmap.output.pattern import Pattern, extract_pattern, pattern_json, pattern_svg, write_pattern
from dmap.output.scene import write_glb
from dmap.output.summary import summary_image, write_summary
from dmap.types import Reconstruction

__all__ = [
    "Pattern",
    "extract_pattern",
    "pattern_json",
    "pattern_svg",
    "summary_image",
    "write_glb",
    "write_outputs",
    "write_pattern",
    "write_summary",
]


def write_outputs(result: Reconstruction, folder: Path) -> None:
    """Write ``garment.glb``, ``pattern.json``, ``pattern.svg`` (the pattern of the final rest garment)
    and ``summary.png`` of ``result`` into ``folder``."""
    pattern = extract_pattern(result.rest.mesh)
    write_glb(folder / "garment.glb", result.garment.mesh, result.body)
    write_pattern(pattern, folder)
    write_summary(folder / "summary.png", result, pattern)
