"""Photos: a bare image file (an internet photo) decoded into a reference's colour.

A photo reference is an image file (PNG, JPEG or WebP) or a frame directory holding only a colour image. It has
no depth and no camera: :func:`gta_core.scene.load_frame` gives it a *nominal* pinhole camera (for its size only)
marked ``posed=False``, so every consumer that needs a pose or metric intrinsics gets a clear
:class:`~gta_core.errors.FrameError` instead of a fake one.

Decoding (Pillow) applies the EXIF orientation, so keypoint pixels are pixels of the image *as it is shown*;
palette, grey and CMYK images become RGB, and a transparent background is composited over white. 16-bit and
float images are refused (save an 8-bit image). Before any pixel is decoded the header's size is checked:
each side must lie in [:data:`MIN_SIDE`, :data:`MAX_SIDE`] pixels and the image must hold at most
``max_pixels`` pixels (decompression bombs are refused on their header).
"""

from __future__ import annotations

import io
import warnings

import numpy as np

from gta_core.errors import FrameError

#: Image files a photo reference may be (lower-case suffixes).
PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp")

#: A photo's sides must lie in this range (pixels): smaller holds no object, larger is a panorama or a bomb.
MIN_SIDE = 16
MAX_SIDE = 16384

_FORMATS = {"png": "PNG", "jpeg": "JPEG", "webp": "WEBP"}


def sniff(data: bytes) -> str | None:
    """``png``, ``jpeg`` or ``webp`` from the magic bytes, else None."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    return None


def _check_size(w: int, h: int, where: str, max_pixels: int) -> None:
    if w * h > max_pixels:
        raise FrameError(f"{where}: image is {w}x{h}, larger than the {max_pixels}-pixel limit")
    if min(w, h) < MIN_SIDE or max(w, h) > MAX_SIDE:
        raise FrameError(
            f"{where}: image is {w}x{h}; a photo reference needs each side between {MIN_SIDE} and {MAX_SIDE} pixels"
        )


def decode_photo(data: bytes, where: str, max_pixels: int) -> np.ndarray:
    """Decode photo bytes to (H, W, 3) uint8 RGB, EXIF orientation applied.

    Raises:
        FrameError: empty, not PNG/JPEG/WebP, truncated or corrupt, a side outside [MIN_SIDE, MAX_SIDE], more
            than ``max_pixels`` pixels, or a 16-bit / float image.
    """
    from PIL import Image, ImageOps, UnidentifiedImageError

    if not data:
        raise FrameError(f"{where}: file is empty")
    kind = sniff(data)
    if kind is None:
        raise FrameError(f"{where}: not a PNG, JPEG or WebP image")
    if kind == "png" and len(data) >= 24 and data[12:16] == b"IHDR":  # the size, before any parser sees the rest
        _check_size(int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big"), where, max_pixels)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = Image.open(io.BytesIO(data), formats=[_FORMATS[kind]])
            _check_size(*im.size, where, max_pixels)
            if im.mode in ("I", "I;16", "I;16B", "I;16L", "I;16N", "F"):
                raise FrameError(f"{where}: colour must be 8-bit, got Pillow mode {im.mode}; save an 8-bit image")
            im = ImageOps.exif_transpose(im) or im
            im.load()
            if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
                rgba = im.convert("RGBA")
                white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
                im = Image.alpha_composite(white, rgba)
            rgb = np.array(im.convert("RGB"), dtype=np.uint8)  # a writable copy
    except FrameError:
        raise
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, EOFError, Image.DecompressionBombError) as e:
        raise FrameError(f"{where}: not a readable {kind.upper()} image (truncated or corrupt: {e})") from None
    except Image.DecompressionBombWarning:
        raise FrameError(f"{where}: image is larger than the decoder's pixel limit (decompression bomb?)") from None
    if rgb.ndim != 3 or rgb.shape[2] != 3:  # pragma: no cover - convert("RGB") always gives three channels
        raise FrameError(f"{where}: could not convert the image to RGB")
    return np.ascontiguousarray(rgb)


__all__ = ["MAX_SIDE", "MIN_SIDE", "PHOTO_SUFFIXES", "decode_photo", "sniff"]
