"""Camera frames as LeRobot ``image`` cells: PNG bytes in the Hugging Face ``{bytes, path}`` struct.

PNG is lossless, so an exported frame decodes to the stored pixels exactly; frames here are
``uint8 (3, H, W)`` (this project's layout), cells are ``(H, W, 3)`` images (LeRobot's).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from fabrivla_rl.errors import DataError


def encode_png(frame: np.ndarray) -> bytes:
    """PNG bytes of one ``uint8 (3, H, W)`` frame.

    Examples:
        >>> data = encode_png(np.zeros((3, 8, 8), np.uint8))
        >>> data[:4]
        b'\\x89PNG'
    """
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(np.asarray(frame, dtype=np.uint8).transpose(1, 2, 0))).save(
        buffer, format="PNG", compress_level=1
    )
    return buffer.getvalue()


def decode_cell(cell: dict | None, root: Path, key: str, size: int | None = None) -> np.ndarray:
    """``uint8 (3, H, W)`` of one ``{bytes, path}`` cell (bytes embedded, or a file under ``root``).

    ``size``: resize to ``size x size`` (bilinear, antialiased); ``None`` keeps the pixels.
    """
    from PIL import Image

    if cell is None or (cell.get("bytes") is None and not cell.get("path")):
        raise DataError(f"image feature {key} has an empty cell")
    try:
        if cell.get("bytes") is not None:
            image = Image.open(io.BytesIO(cell["bytes"]))
        else:
            path = Path(cell["path"])
            image = Image.open(path if path.is_absolute() else root / path)
        image = image.convert("RGB")
    except OSError as err:
        raise DataError(f"image feature {key}: cannot decode a frame ({err})") from err
    if size is not None and image.size != (size, size):
        image = image.resize((size, size), Image.Resampling.BILINEAR)
    return np.asarray(image, dtype=np.uint8).transpose(2, 0, 1).copy()
