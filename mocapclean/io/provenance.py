"""What mocapclean records in the files it writes, in every format.

The record (a USD layer's ``customLayerData["mocapclean"]``, an Alembic archive's user
description as JSON) holds the tool version, the run's parameters, the source's path and sha256,
and per mesh the frames written (first and last time, number of samples) and their QA.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mocapclean import __version__

__all__ = ["frames_record", "provenance_record"]


def frames_record(times: np.ndarray, keep: tuple[float, float] | None = None) -> dict:
    """The first and last time written and the number of samples: of ``times`` within ``keep`` (inclusive)."""
    kept = times if keep is None else times[(times >= keep[0]) & (times <= keep[1])]
    return {"first": float(kept[0]), "last": float(kept[-1]), "samples": int(kept.size)}


def provenance_record(parameters, source: Path, fingerprint: str, meshes: Mapping[str, dict]) -> dict:
    """The record of a written file: tool version, ``parameters``, the source and ``meshes`` (prim -> entry)."""
    return {
        "version": __version__,
        "parameters": parameters,
        "source": {"path": str(source.resolve()), "sha256": fingerprint},
        "meshes": dict(meshes),
    }
