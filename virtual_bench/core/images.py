"""BCAM images: the field's .daq files, and 8/16-bit PNG, GIF, TIFF (SPEC 4).

Order of calls: `read_image(path, sensor=None)` -> `Image`; `write_daq(image, path)` and
`write_png(image, path)` write one (atomically). An Image carries its pixels, sensor,
pitch, analysis bounds and metadata. In a .daq file row 0 is the header (six big-endian
16-bit integers j_max, i_max, top, left, bottom, right, then a NUL-terminated results
string from byte 12) and is never analysed. Bounds are inclusive pixel indices.

As the field's software does: a short .daq file (trailing zero bytes dropped, as the field
writes them) is filled with zeros up to the header's size; an 8-bit PNG, GIF or TIFF whose
row 0 holds a header consistent with the image gives its bounds and results string (and
this lab's 8-bit PNGs carry one); the sensor, and so the pixel pitch, follows from the image
size (344 x 244 TC255P 10 um, 700 x 520 ICX424 7.4 um), and an image of any other size is
refused unless the caller names the sensor. An image without a header gets its sensor's
driver bounds (`core.sensors`). Every malformed file raises `ImageFileError` naming the
file and what is wrong. Limits are checked before anything is decoded or allocated: a
file of at most MAX_FILE_BYTES, an image of at most MAX_PIXELS pixels and MAX_SIDE on a
side, whatever its header or its PNG/GIF/TIFF size claims (an 85-byte PNG can claim
gigapixels). It analyses nothing (see `core.spots`).
"""
from __future__ import annotations

import io
import os
import struct
import warnings
from dataclasses import dataclass, field

import numpy as np
from PIL import Image as PILImage, UnidentifiedImageError

from .atomic import write_bytes_atomic
from .reading import open_regular, sha256_file
from .sensors import Sensor, sensor_by_name, sensor_for_size, unknown_size_message

HEADER_BYTES = 12  # j_max, i_max, top, left, bottom, right: big-endian int16
#: The largest image read: 1 Mpixel, 4096 on a side (the BCAMs' sensors: 84 and 364
#: kpixel; the spot analysis of a 1 Mpixel image takes about 0.6 GB at worst,
#: benchmarks/spot_speed.py); and the largest file (a 1 Mpixel 16-bit TIFF is 2 MB).
MAX_PIXELS, MAX_SIDE = 1 << 20, 4096
MAX_FILE_BYTES = 16 << 20
#: The pixel pitches an image may be given (um): every BCAM sensor's lies well inside
PITCH_RANGE_UM = (1.0, 100.0)


def sha256_image(path) -> str:
    """The SHA-256 (hex) of an image file, read within MAX_FILE_BYTES (`core.reading`'s
    OSError for a file that is not regular or larger): a sidecar's checksum."""
    return sha256_file(path, max_bytes=MAX_FILE_BYTES)


def check_size(name: str, rows: int, columns: int) -> None:
    """ImageFileError naming `name` for an image larger than MAX_PIXELS or MAX_SIDE."""
    if rows > MAX_SIDE or columns > MAX_SIDE or rows * columns > MAX_PIXELS:
        raise ImageFileError(f"{name}: {columns} x {rows} pixels: larger than this lab reads "
                             f"(at most {MAX_PIXELS} pixels, {MAX_SIDE} on a side; a BCAM's "
                             "sensor has 344 x 244 or 700 x 520)")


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
    sensor: str | None = None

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


def _header(data: bytes) -> tuple[int, ...]:
    """The six header numbers j_max, i_max, top, left, bottom, right of data[:12]."""
    return struct.unpack(">6h", data[:HEADER_BYTES])


def _daq(path: str, data: bytes) -> tuple[np.ndarray, tuple, str]:
    """(pixels (rows, columns) uint8, bounds, results) of .daq content; a short file is
    filled with zeros up to the header's size, as the field's reader does."""
    if len(data) < HEADER_BYTES:
        raise ImageFileError(f"{path}: {len(data)} bytes, too short for the .daq header "
                             f"({HEADER_BYTES})")
    j_max, i_max, top, left, bottom, right = _header(data)
    if j_max < 1 or i_max < 0:
        raise ImageFileError(f"{path}: header gives j_max {j_max}, i_max {i_max}: expected "
                             "j_max >= 1 and i_max >= 0")
    if i_max + 1 < HEADER_BYTES + 1:
        raise ImageFileError(f"{path}: width {i_max + 1} cannot hold the 12-byte header")
    check_size(path, j_max + 1, i_max + 1)
    n = (j_max + 1) * (i_max + 1)
    full = data[:n].ljust(n, b"\0")  # the field drops trailing zero bytes
    pix = np.frombuffer(full, dtype=np.uint8).reshape(j_max + 1, i_max + 1).copy()
    results = data[HEADER_BYTES:i_max + 1].split(b"\0")[0].decode("latin-1")
    return pix, (top, left, bottom, right), results


def _row0_header(pix: np.ndarray) -> tuple[tuple, str] | None:
    """(bounds, results) of the .daq header in row 0 of an 8-bit image, when its numbers
    are consistent with the image (size and bounds inside it); None otherwise."""
    rows, cols = pix.shape
    if pix.dtype != np.uint8 or cols < HEADER_BYTES + 1:
        return None
    row0 = pix[0].tobytes()
    j_max, i_max, top, left, bottom, right = _header(row0)
    if (j_max, i_max) != (rows - 1, cols - 1):
        return None
    if not (1 <= top <= bottom < rows and 0 <= left <= right < cols):
        return None
    return (top, left, bottom, right), row0[HEADER_BYTES:].split(b"\0")[0].decode("latin-1")


def _sensor_of(name: str, pix: np.ndarray, sensor: Sensor | str | None,
               pitch_um: float | None) -> tuple[Sensor | None, float]:
    """The image's sensor and pitch: as the caller said, or from the size."""
    rows, cols = pix.shape
    if sensor is not None:
        s = sensor if isinstance(sensor, Sensor) else sensor_by_name(sensor)
        return s, float(pitch_um) if pitch_um is not None else s.pitch_um
    s = sensor_for_size(cols, rows)
    if s is None and pitch_um is None:
        raise ImageFileError(f"{name}: {unknown_size_message(cols, rows)}")
    return s, float(pitch_um) if pitch_um is not None else s.pitch_um


def check_pitch(pitch_um, where: str) -> None:
    """ImageFileError naming where for a pixel pitch (um; a sidecar's pitch_um) that is no
    number in PITCH_RANGE_UM; None (the sensor's own pitch) passes."""
    if pitch_um is not None and not (isinstance(pitch_um, (int, float))
                                     and PITCH_RANGE_UM[0] <= pitch_um <= PITCH_RANGE_UM[1]):
        raise ImageFileError(f"{where}: pixel pitch {pitch_um!r} (a sidecar's pitch_um): "
                             f"expected {PITCH_RANGE_UM[0]:g} to {PITCH_RANGE_UM[1]:g} um")


def _image(name: str, pix: np.ndarray, bounds, results: str, fmt: str,
           sensor: Sensor | str | None, pitch_um: float | None) -> Image:
    check_pitch(pitch_um, name)
    s, pitch = _sensor_of(name, pix, sensor, pitch_um)
    if bounds is None:  # no header: a real acquisition's bounds are the driver's
        same = s is not None and pix.shape == (s.rows, s.columns)
        bounds = s.driver_bounds if same else None
    return Image(pix, pitch_um=pitch, bounds=bounds, results=results, name=name,
                 metadata={"format": fmt}, sensor=s.name if s is not None else None)


def image_from_daq_bytes(data: bytes, name: str, *, sensor: Sensor | str | None = None,
                         pitch_um: float | None = None) -> Image:
    """The Image held by .daq file content (e.g. fetched over a network); errors name
    `name` as they would a file. Sensor and pitch as for `read_image`."""
    if not data:
        raise ImageFileError(f"{name}: empty .daq data")
    if len(data) > MAX_FILE_BYTES:
        raise ImageFileError(f"{name}: {len(data)} bytes, more than {MAX_FILE_BYTES}")
    pix, bounds, results = _daq(name, data)
    return _image(name, pix, bounds, results, "daq", sensor, pitch_um)


def read_image(path: str | os.PathLike, *, sensor: Sensor | str | None = None,
               pitch_um: float | None = None) -> Image:
    """Read a .daq, PNG (8/16-bit), GIF or TIFF file (see the module docstring).

    sensor (a Sensor or its name): the sensor that took the image, needed only when the
    size is not a known sensor's; pitch_um overrides the pitch (a session's sidecar).
    Non-.daq files without a header in row 0 keep their row 0 pixels but, as for .daq,
    never analyse them."""
    path = os.fspath(path)
    try:
        with open_regular(path, "rb") as f:
            if os.fstat(f.fileno()).st_size > MAX_FILE_BYTES:
                raise ImageFileError(f"{path}: larger than {MAX_FILE_BYTES} bytes: not a BCAM "
                                     "image")
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise ImageFileError(f"{path}: cannot read: {e.strerror or e}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ImageFileError(f"{path}: larger than {MAX_FILE_BYTES} bytes: not a BCAM image")
    if not data:
        raise ImageFileError(f"{path}: empty file")
    if path.lower().endswith(".daq"):
        pix, bounds, results = _daq(path, data)
        return _image(path, pix, bounds, results, "daq", sensor, pitch_um)
    pix, fmt = _pillow(path, data)
    head = _row0_header(pix)
    bounds, results = head if head is not None else (None, "")
    img = _image(path, pix, bounds, results, fmt, sensor, pitch_um)
    img.metadata["row0_header"] = head is not None
    return img


def _pillow(path: str, data: bytes) -> tuple[np.ndarray, str]:
    """The pixels of a PNG, GIF or TIFF file's content, its claimed size checked first."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", PILImage.DecompressionBombWarning)
            im = PILImage.open(io.BytesIO(data))
    except (PILImage.DecompressionBombError, PILImage.DecompressionBombWarning):
        raise ImageFileError(f"{path}: claims more pixels than this lab reads (at most "
                             f"{MAX_PIXELS})") from None
    except UnidentifiedImageError:
        raise ImageFileError(f"{path}: not an image file (expected .daq, PNG, GIF or TIFF)") from None
    except (OSError, SyntaxError, ValueError) as e:
        raise ImageFileError(f"{path}: damaged image file: {e}") from None
    with im:
        check_size(path, im.size[1], im.size[0])
        return _decoded(path, im)


def _decoded(path: str, im) -> tuple[np.ndarray, str]:
    """The greyscale pixels of an opened Pillow image, 16 bits kept."""
    try:
        im.load()
        fmt = im.format
        if im.mode in ("I;16", "I;16B", "I;16L", "I"):
            arr = np.asarray(im, dtype=np.int64)
            if arr.size and (arr.min() < 0 or arr.max() > 65535):
                raise ImageFileError(f"{path}: pixel values outside 0..65535")
            arr = arr.astype(np.uint16)
        else:
            arr = np.asarray(im.convert("L"), dtype=np.uint8)
    except ImageFileError:
        raise
    except (OSError, SyntaxError, ValueError, EOFError, MemoryError) as e:
        raise ImageFileError(f"{path}: damaged image file: {e}") from None
    if arr.ndim != 2 or arr.shape[0] < 2:
        raise ImageFileError(f"{path}: {arr.shape} pixels: expected a greyscale image of "
                             "at least 2 rows")
    return arr, fmt


def daq_bytes(image: Image, *, short: bool = False) -> bytes:
    """The .daq file content of an 8-bit image (the header overwrites row 0); short:
    without its trailing zero bytes, as the field writes it (never shorter than the
    header)."""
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
    data = pix.tobytes()
    return data.rstrip(b"\0").ljust(HEADER_BYTES, b"\0") if short else data


#: zlib's level for PNG: 1 encodes a noisy frame 1.7-4x faster than the default 6 and
#: makes it 4-19 % larger (a TC255P frame: 8 against 13 ms, 133 against 128 kB at 16 bits)
PNG_COMPRESS_LEVEL = 1


def write_daq(image: Image, path: str | os.PathLike, *, overwrite: bool = True) -> None:
    """Write an 8-bit image as .daq, atomically (overwrite=False: never over a file)."""
    write_bytes_atomic(os.fspath(path), daq_bytes(image), overwrite=overwrite)


def write_png(image: Image, path: str | os.PathLike, *, overwrite: bool = True) -> None:
    """Write an image as 8- or 16-bit greyscale PNG, atomically (its 16-bit twin
    `pixels16` when it has one; overwrite=False: never over a file). An 8-bit PNG carries
    the .daq header in row 0, as the field's do; a 16-bit one has none."""
    buf = io.BytesIO()
    p = image.pixels if image.pixels16 is None else image.pixels16
    if p.dtype == np.uint8 and p.shape[1] > HEADER_BYTES:
        p = np.frombuffer(daq_bytes(image), np.uint8).reshape(p.shape)
    im = PILImage.fromarray(p) if p.dtype == np.uint8 else \
        PILImage.fromarray(p.astype(np.uint16))
    im.save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    write_bytes_atomic(os.fspath(path), buf.getvalue(), overwrite=overwrite)
