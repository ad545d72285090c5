"""A site's map at screen resolution, pure: one PNG at most ``MAX_PX`` on its long side, however
many cells the map has (a 6000 x 4000 map at 5 cm is drawn from 2048 x 1366 pixels: a pixel is
blocked where any of its cells is, so a wall one cell thick stays)."""

from __future__ import annotations

import io
import math

import numpy as np

MAX_PX = 2048
FREE, BLOCKED = (246, 246, 241), (58, 58, 62)


def map_picture(grid, max_px: int = MAX_PX) -> tuple[bytes, dict]:
    """(the PNG, where it lies: {"x0", "y0", "x1", "y1"} in metres, "pixel_m", "cells": [cols, rows]})."""
    from PIL import Image

    occ = np.asarray(grid.occ, dtype=bool)
    rows, cols = occ.shape
    k = max(1, math.ceil(max(rows, cols) / max_px))
    pr, pc = -rows % k, -cols % k
    if pr or pc:  # (the last block row and column padded with free cells)
        occ = np.pad(occ, ((0, pr), (0, pc)))
    blocks = occ.reshape(occ.shape[0] // k, k, occ.shape[1] // k, k).any(axis=(1, 3))
    rgb = np.where(blocks[..., None], np.array(BLOCKED, np.uint8), np.array(FREE, np.uint8))
    buf = io.BytesIO()
    Image.fromarray(rgb, "RGB").save(buf, format="PNG", optimize=False, compress_level=6)
    ox, oy, _yaw = grid.origin
    px = k * grid.resolution
    # (padding is at the image's right and bottom: the bottom is the world's low y)
    where = {"x0": ox, "y0": oy + rows * grid.resolution - blocks.shape[0] * px, "x1": ox + blocks.shape[1] * px,
             "y1": oy + rows * grid.resolution, "pixel_m": px, "cells": [cols, rows]}
    return buf.getvalue(), where
