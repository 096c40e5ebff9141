"""OpenEXR heat maps of per-vertex, per-frame values: rows are frames, columns are vertices.

Channels are float32, ZIP-compressed (lossless), so a compositor or a script reads back exactly
the values written. OpenEXR 3.x writes a non-contiguous numpy array wrongly without an error, so
every channel is handed over as a C-contiguous float32 copy.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

from mocapclean.errors import OutputError
from mocapclean.io.atomic import atomic_output

__all__ = ["write_heatmap"]


def write_heatmap(path: str | os.PathLike, channels: Mapping[str, np.ndarray], metadata: Mapping[str, str]) -> None:
    """Write a single-part scanline EXR of equal-shaped channels, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.exr`` file.
    channels : mapping of str to (T, n) array_like
        Channel name -> values; rows are frames, columns vertices (converted to float32).
    metadata : mapping of str to str
        Extra header attributes (e.g. ``mocapclean:timeCodes`` as JSON), stored as string attributes.

    Raises
    ------
    OutputError
        No channel, channels of different or empty shapes, or a failed write (no file is left).
    """
    import OpenEXR

    arrays = {name: np.ascontiguousarray(values, dtype=np.float32) for name, values in channels.items()}
    shapes = {array.shape for array in arrays.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2 or 0 in next(iter(shapes)):
        raise OutputError(f"{path}: an EXR heat map needs channels of one non-empty 2-d shape, got {sorted(shapes)}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **metadata}
    with atomic_output(path) as tmp:
        try:
            with OpenEXR.File(header, arrays) as image:
                image.write(str(tmp))
        except (RuntimeError, TypeError, ValueError) as error:
            raise OutputError(f"{path}: writing the EXR failed: {error}") from None
