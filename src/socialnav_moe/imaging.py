"""The one way every stage opens an image: checked first, then converted to 8-bit RGB.

Training, evaluation, augmentation, the probes, the reports and inference all call
:func:`open_rgb`, so an image reads the same everywhere, whatever its mode:

- 8-bit RGB is kept as it is; grey (``L``), palette (``P``), ``CMYK``, ``YCbCr`` and the
  others go through Pillow's own ``convert("RGB")``;
- 16- and 32-bit integer grey (``I;16*``, ``I``, what 16-bit PNGs open as) is scaled from
  0..65535 to 0..255 (Pillow's own conversion would clip it to white); float grey (``F``) is
  clipped to 0..255;
- transparency (``RGBA``, ``LA``, ``PA``, a palette or grey image with a transparent colour) is
  composited on white, so a transparent pixel reads as white rather than as whatever colour the
  file stored under it.

:func:`image_problem` is the validator's check (``validate-data`` and every reader of a dataset):
the file decodes fully, each side has at least :data:`MIN_SIDE` pixels and the image claims at
most :data:`MAX_PIXELS` (a decompression bomb is refused from its header, before it is decoded).
"""

from __future__ import annotations

from pathlib import Path

from socialnav_moe.errors import InputError

MIN_SIDE = 8                 # a 1x1 (or 4x4) "image" is a broken export, not a camera frame
MAX_PIXELS = 64_000_000      # 64 megapixels: above any camera SNEI-like data comes from
_INT_MODES = ("I", "I;16", "I;16B", "I;16L", "I;16N")


def to_rgb(im):
    """``im`` (a PIL image of any mode) as 8-bit RGB, by the rules of the module docstring."""
    import numpy as np
    from PIL import Image

    if im.mode == "RGB":
        return im.copy()
    if im.mode in _INT_MODES or im.mode == "F":
        arr = np.asarray(im, dtype=np.float64)
        arr = arr / 257.0 if im.mode in _INT_MODES else arr
        grey = np.clip(np.rint(arr), 0, 255).astype(np.uint8)
        return Image.fromarray(grey, mode="L").convert("RGB")
    if im.mode in ("RGBA", "LA", "PA", "La", "RGBa") or "transparency" in im.info:
        rgba = im.convert("RGBA")
        white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        return Image.alpha_composite(white, rgba).convert("RGB")
    return im.convert("RGB")


def _size_problem(width: int, height: int) -> str | None:
    if width < MIN_SIDE or height < MIN_SIDE:
        return f"is {width}x{height} pixels, smaller than {MIN_SIDE}x{MIN_SIDE}"
    if width * height > MAX_PIXELS:
        return (f"claims {width}x{height} pixels ({width * height / 1e6:.0f} megapixels), "
                f"more than the {MAX_PIXELS // 1_000_000}-megapixel limit")
    return None


def image_problem(path: str | Path) -> str | None:
    """None if ``path`` is an image :func:`open_rgb` reads; else why not, in a few words.

    A truncated file fails (whatever ``ImageFile.LOAD_TRUNCATED_IMAGES`` says elsewhere), and so
    does an image whose header claims too many pixels (checked before any pixel is decoded).
    """
    from PIL import Image, ImageFile

    path = Path(path)
    saved = ImageFile.LOAD_TRUNCATED_IMAGES
    ImageFile.LOAD_TRUNCATED_IMAGES = False
    try:
        with Image.open(path) as im:
            problem = _size_problem(*im.size)
            if problem:
                return f"image {path} {problem}"
            im.verify()
        with Image.open(path) as im:
            im.load()
    except Image.DecompressionBombError:
        return f"image {path} claims more pixels than the {MAX_PIXELS // 1_000_000}-megapixel limit"
    except Exception as exc:  # noqa: BLE001 - Pillow raises many types for bad files
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return f"unreadable image {path}: {msg}"
    finally:
        ImageFile.LOAD_TRUNCATED_IMAGES = saved
    return None


def open_rgb(path: str | Path):
    """The image at ``path`` as a fully loaded 8-bit RGB PIL image (the file is closed)."""
    from PIL import Image

    with Image.open(path) as im:
        problem = _size_problem(*im.size)
        if problem:   # a file that changed after validation still never decodes a bomb
            raise InputError(path, f"image {problem}")
        im.load()
        return to_rgb(im)
