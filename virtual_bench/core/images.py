"""BCAM images: the field's .daq files, and 8/16-bit PNG, GIF, TIFF (SPEC 4).

Order of calls: `read_image(path)` -> `Image`; `write_daq(image, path)` and
`write_png(image, path)` write one (atomically). An Image carries its pixels, pitch,
analysis bounds and metadata. In a .daq file row 0 is the header (six big-endian 16-bit
integers j_max, i_max, top, left, bottom, right, then a NUL-terminated results string
from byte 12) and is never analysed. Bounds are inclusive pixel indices. Every malformed
file raises `ImageFileError` naming the file and what is wrong.
"""
from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass, field

import numpy as np
from PIL import Image as PILImage, UnidentifiedImageError

from .atomic import write_bytes_atomic


class ImageFileError(ValueError):
    """An image file that cannot be read as a BCAM image; the message says why."""


@dataclass
class Image:
    """pixels: (rows, columns) uint8 or uint16, row 0 included (the header row of .daq).
    bounds: (top, left, bottom, right) inclusive, the analysis area. pitch_um: pixel size."""

    pixels: np.ndarray
    pitch_um: float = 10.0
    bounds: tuple[int, int, int, int] | None = None
    results: str = ""
    metadata: dict = field(default_factory=dict)
    name: str = "image"
    #: (rows, columns) uint16: the same exposure digitised at 16 bits, when a camera (the
    #: simulated one) has it; `write_png` writes it instead of the pixels.
    pixels16: np.ndarray | None = None

    def __post_init__(self):
        p = np.asarray(self.pixels)
        if p.ndim != 2 or p.shape[0] < 2 or p.shape[1] < 1:
            raise ImageFileError(f"{self.name}: pixels have shape {p.shape}, expected "
                                 "(rows >= 2, columns >= 1)")
        self.pixels = p
        if self.bounds is None:
            self.bounds = (1, 0, p.shape[0] - 1, p.shape[1] - 1)
        top, left, bottom, right = (int(b) for b in self.bounds)
        if not (1 <= top <= bottom < p.shape[0] and 0 <= left <= right < p.shape[1]):
            raise ImageFileError(
                f"{self.name}: analysis bounds top {top} left {left} bottom {bottom} right "
                f"{right} are not inside rows 1..{p.shape[0] - 1} and columns "
                f"0..{p.shape[1] - 1} (row 0 is the header)")
        self.bounds = (top, left, bottom, right)

    @property
    def roi(self) -> np.ndarray:
        """The analysis area, (rows, columns), a view."""
        t, l, b, r = self.bounds
        return self.pixels[t:b + 1, l:r + 1]


def _daq(path: str, data: bytes) -> Image:
    if len(data) < 12:
        raise ImageFileError(f"{path}: {len(data)} bytes, too short for the .daq header (12)")
    j_max, i_max, top, left, bottom, right = struct.unpack(">6h", data[:12])
    if j_max < 1 or i_max < 0:
        raise ImageFileError(f"{path}: header gives j_max {j_max}, i_max {i_max}: expected "
                             "j_max >= 1 and i_max >= 0")
    n = (j_max + 1) * (i_max + 1)
    if i_max + 1 < 13:
        raise ImageFileError(f"{path}: width {i_max + 1} cannot hold the 12-byte header")
    if len(data) < n:
        raise ImageFileError(f"{path}: {len(data)} bytes, expected {n} for "
                             f"{i_max + 1} x {j_max + 1} pixels (file truncated?)")
    pix = np.frombuffer(data[:n], dtype=np.uint8).reshape(j_max + 1, i_max + 1).copy()
    results = data[12:i_max + 1].split(b"\0")[0].decode("latin-1")
    return Image(pix, bounds=(top, left, bottom, right), results=results,
                 name=path, metadata={"format": "daq"})


def image_from_daq_bytes(data: bytes, name: str) -> Image:
    """The Image held by .daq file content (e.g. fetched over a network); errors name
    `name` as they would a file."""
    if not data:
        raise ImageFileError(f"{name}: empty .daq data")
    return _daq(name, data)


def read_image(path: str | os.PathLike, *, pitch_um: float | None = None) -> Image:
    """Read a .daq, PNG (8/16-bit), GIF or TIFF file. pitch_um defaults to 10 (TC255P).

    Non-.daq files have no header row in the file: row 0 of their pixels is kept but,
    as for .daq, never analysed."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise ImageFileError(f"{path}: cannot read: {e.strerror}") from None
    if not data:
        raise ImageFileError(f"{path}: empty file")
    if path.lower().endswith(".daq"):
        img = _daq(path, data)
    else:
        img = _pillow(path)
    if pitch_um is not None:
        img.pitch_um = float(pitch_um)
    return img


def _pillow(path: str) -> Image:
    try:
        with PILImage.open(path) as im:
            im.load()
            fmt = im.format
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(im, dtype=np.int64)
                if arr.min() < 0 or arr.max() > 65535:
                    raise ImageFileError(f"{path}: pixel values outside 0..65535")
                arr = arr.astype(np.uint16)
            else:
                arr = np.asarray(im.convert("L"), dtype=np.uint8)
    except UnidentifiedImageError:
        raise ImageFileError(f"{path}: not an image file (expected .daq, PNG, GIF or TIFF)") from None
    except (OSError, SyntaxError, ValueError) as e:
        if isinstance(e, ImageFileError):
            raise
        raise ImageFileError(f"{path}: damaged image file: {e}") from None
    return Image(arr, name=path, metadata={"format": fmt})


def daq_bytes(image: Image) -> bytes:
    """The .daq file content of an 8-bit image (the header overwrites row 0)."""
    if image.pixels.dtype != np.uint8:
        raise ImageFileError(f"{image.name}: .daq holds 8-bit pixels, got {image.pixels.dtype}")
    rows, cols = image.pixels.shape
    if cols < 13:
        raise ImageFileError(f"{image.name}: {cols} columns cannot hold the .daq header")
    pix = image.pixels.copy()
    head = struct.pack(">6h", rows - 1, cols - 1, *image.bounds)
    res = image.results.encode("latin-1", "replace")[: cols - 13] + b"\0"
    row0 = (head + res).ljust(cols, b"\0")
    pix[0] = np.frombuffer(row0, dtype=np.uint8)
    return pix.tobytes()


def write_daq(image: Image, path: str | os.PathLike) -> None:
    """Write an 8-bit image as .daq, atomically."""
    write_bytes_atomic(os.fspath(path), daq_bytes(image))


def write_png(image: Image, path: str | os.PathLike) -> None:
    """Write an image as 8- or 16-bit greyscale PNG, atomically (its 16-bit twin
    `pixels16` when it has one)."""
    buf = io.BytesIO()
    p = image.pixels if image.pixels16 is None else image.pixels16
    im = PILImage.fromarray(p) if p.dtype == np.uint8 else \
        PILImage.fromarray(p.astype(np.uint16))
    im.save(buf, format="PNG")
    write_bytes_atomic(os.fspath(path), buf.getvalue())
