"""Image resampling shared by the cache and the policies that resize what they see
(numpy and Pillow)."""

from __future__ import annotations

import numpy as np


def resize_area(images: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize ``(N, H, W, 3) uint8`` images with an area (box) filter.

    Pillow does it: ``Image.reduce`` averages exact pixel blocks for integer factors
    (rounded, within one grey level of the exact mean), the ``BOX`` filter averages the
    fractional footprints otherwise.
    """
    from PIL import Image

    n, height, width, channels = images.shape
    out_h, out_w = size
    if (height, width) == (out_h, out_w):
        return np.ascontiguousarray(images)
    if height % out_h == 0 and width % out_w == 0:
        factor = (width // out_w, height // out_h)
        resize = lambda picture: picture.reduce(factor)  # noqa: E731
    else:
        resize = lambda picture: picture.resize((out_w, out_h), Image.Resampling.BOX)  # noqa: E731
    out = np.empty((n, out_h, out_w, channels), np.uint8)
    for k in range(n):
        out[k] = np.asarray(resize(Image.fromarray(images[k]))).reshape(out_h, out_w, channels)
    return out
