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

#: photo references made from frames: margin around the keypoints (fraction of the image's shorter side), the
#: photo's longer side (px), JPEG quality
PHOTO_MARGIN = 0.25
PHOTO_SIDE = 512
PHOTO_QUALITY = 85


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


def photo_crop(
    color: np.ndarray,
    keypoints: dict[str, tuple[float, float]],
    margin: float = PHOTO_MARGIN,
    side: int = PHOTO_SIDE,
    quality: int = PHOTO_QUALITY,
) -> tuple[bytes, dict[str, tuple[float, float]]]:
    """A colour image (H, W, 3) uint8 RGB turned into a photo: cropped around its keypoints, scaled, JPEG bytes.

    The crop is the keypoints' bounding box grown by ``margin`` times the image's shorter side on every side
    (clipped to the image); it is scaled so its longer side is ``side`` pixels. Keypoints follow the crop and
    the scale, pixel centres kept at integers.

    Returns:
        the JPEG bytes and the keypoints ``{name: (u, v)}`` in the photo.
    """
    import cv2

    if not keypoints:
        raise FrameError("a photo crop needs at least one keypoint to crop around")
    h0, w0 = color.shape[:2]
    uv = np.array(list(keypoints.values()), dtype=np.float64).reshape(-1, 2)
    m = margin * min(w0, h0)
    x0 = int(max(0, np.floor(uv[:, 0].min() - m)))
    y0 = int(max(0, np.floor(uv[:, 1].min() - m)))
    x1 = int(min(w0, np.ceil(uv[:, 0].max() + m) + 1))
    y1 = int(min(h0, np.ceil(uv[:, 1].max() + m) + 1))
    crop = color[y0:y1, x0:x1]
    h, w = crop.shape[:2]
    s = side / max(w, h)
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    resized = cv2.resize(crop, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC)
    ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(resized[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV cannot fail on a uint8 image
        raise FrameError("could not encode the photo")
    sx, sy = nw / w, nh / h
    kps = {n: ((u - x0 + 0.5) * sx - 0.5, (v - y0 + 0.5) * sy - 0.5) for n, (u, v) in keypoints.items()}
    return jpg.tobytes(), kps


__all__ = [
    "MAX_SIDE",
    "MIN_SIDE",
    "PHOTO_MARGIN",
    "PHOTO_QUALITY",
    "PHOTO_SIDE",
    "PHOTO_SUFFIXES",
    "decode_photo",
    "photo_crop",
    "sniff",
]
