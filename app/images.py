"""Patches from requests: JSON 2-D arrays pass through (the engine checks shape and values),
base64 PNG (8/16-bit grey; colour averaged over its channels, Förstner Part IV) is decoded with
Pillow into a float array. Decoding errors are ``InvalidInput`` with the field's path."""

from __future__ import annotations

import base64
import binascii
import io
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError
from pydantic import TypeAdapter, ValidationError

from engine.errors import ComputeLimitExceeded, InvalidInput
from schemas.common import Matrix
from schemas.matching import PngPatch

MAX_PIXELS = 4_000_000


def decode_png(data: str, path: tuple) -> np.ndarray:
    """Grey values (float, as stored: 0…255 or 0…65535) of a base64 PNG."""
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InvalidInput("png_base64 is not valid base64", path=(*path, "png_base64")) \
            from exc
    try:
        with Image.open(io.BytesIO(raw)) as im:
            if im.format != "PNG":
                raise InvalidInput(f"expected a PNG, got {im.format}",
                                   path=(*path, "png_base64"))
            if im.width * im.height > MAX_PIXELS:
                raise InvalidInput(f"the PNG has {im.width}×{im.height} pixels; a patch may "
                                   f"have at most {MAX_PIXELS}", path=(*path, "png_base64"))
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I", "L", "F"):
                arr = np.asarray(im, dtype=float)
            elif im.mode in ("LA", "RGB", "RGBA", "P", "PA", "1"):
                rgb = im.convert("RGBA" if "A" in im.mode or im.mode == "P" else "RGB")
                arr = np.asarray(rgb, dtype=float)[..., :3].mean(axis=2)
            else:
                arr = np.asarray(im.convert("L"), dtype=float)
    except Image.DecompressionBombError as exc:            # a pixel count beyond Pillow's
        raise ComputeLimitExceeded(                         # guard: refused before decoding
            f"the PNG declares too many pixels ({exc}); a patch may have at most "
            f"{MAX_PIXELS}", path=(*path, "png_base64"), limit=MAX_PIXELS) from None
    except ValueError as exc:       # e.g. "Decompressed Data Too Large" (a text-chunk bomb)
        raise InvalidInput(f"png_base64 is not an acceptable PNG ({exc}): its chunks "
                           "decompress to more than Pillow allows",
                           path=(*path, "png_base64")) from None
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise InvalidInput(f"png_base64 is not a readable PNG ({exc})",
                           path=(*path, "png_base64")) from exc
    return arr


_MATRIX = TypeAdapter(Matrix)


def _first_error(exc: ValidationError, path: tuple) -> InvalidInput:
    err = exc.errors()[0]
    return InvalidInput(f"{err['msg']}", path=(*path, *err["loc"]))


def patch_array(value: Any, path: tuple) -> np.ndarray:
    """A patch field of a request: ``{"png_base64": …}`` decoded, or a JSON 2-D array of
    finite numbers (booleans and strings refused, with the element's path)."""
    if isinstance(value, dict):
        try:
            png = PngPatch.model_validate(value)
        except ValidationError as exc:
            raise _first_error(exc, path) from exc
        return decode_png(png.png_base64, path)
    if not isinstance(value, list):
        raise InvalidInput("a patch is a 2-D array of numbers or {\"png_base64\": …}",
                           path=path)
    try:
        rows = _MATRIX.validate_python(value)
    except ValidationError as exc:
        raise _first_error(exc, path) from exc
    if len({len(r) for r in rows}) > 1:
        lengths = [len(r) for r in rows]
        bad = next(i for i, n in enumerate(lengths) if n != lengths[0])
        raise InvalidInput(f"a patch must be rectangular: row {bad} has {lengths[bad]} values, "
                           f"row 0 has {lengths[0]}", path=(*path, bad))
    return np.asarray(rows, dtype=float)


def encode_png(array: np.ndarray, bits: int = 8) -> str:
    """Base64 PNG of integer grey values (for tests, examples and clients)."""
    a = np.asarray(array)
    if bits == 8:
        im = Image.fromarray(np.clip(np.rint(a), 0, 255).astype(np.uint8))
    else:
        im = Image.fromarray(np.clip(np.rint(a), 0, 65535).astype(np.uint16))
    buf = io.BytesIO()
    im.save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode("ascii")
