"""Image files in and out: the only module that imports OpenImageIO.

Pixels are numpy arrays (H, W, C) float32, row 0 the top row of the file (the row a viewer
shows first). Nothing here converts colour unless asked: :func:`read_image` returns the
stored values (8-bit files scaled to 0..1), :func:`write_image` writes EXR as linear float32
and PNG as 8-bit, sRGB-encoded by default.

Writes are atomic: the file is written under a temporary name in the destination folder
and moved over the destination with :func:`os.replace`, so a reader never sees a half
written file and a failed write leaves neither a partial file nor a temporary behind.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from hairtool.errors import HairtoolError, InputError, UsageError

#: Extensions :func:`write_image` writes, and the pixel format each is written with.
WRITE_FORMATS = {".exr": "float", ".png": "uint8"}

#: Channel names by channel count (C > 4 is written to EXR only, as ch0, ch1, ...).
CHANNEL_NAMES = {1: ("Y",), 2: ("Y", "A"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}


# --------------------------------------------------------------------------- transfer functions
def encode_srgb(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB encoding of linear values in [0, 1] (float64 out)."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def decode_srgb(encoded: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_srgb` (float64 out; values outside [0, 1] are clamped)."""
    x = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def _colour_channels(nchannels: int) -> slice:
    """The channels a transfer function applies to: all but a trailing alpha (YA, RGBA)."""
    return slice(0, nchannels - 1) if nchannels in (2, 4) else slice(0, nchannels)


def png_codes(pixels: np.ndarray, srgb: bool = True) -> np.ndarray:
    """(H, W, C) uint8: the 8-bit codes a PNG stores for float pixels (H, W, C): NaN as 0, clamped
    to [0, 1], the colour channels sRGB-encoded when ``srgb`` (never a trailing alpha), x 255
    rounded half to even. What :func:`write_image` writes for float pixels."""
    values = np.nan_to_num(np.asarray(pixels, dtype=np.float64), nan=0.0)
    values = np.clip(values, 0.0, 1.0)
    if srgb:
        colour = _colour_channels(values.shape[2])
        values[:, :, colour] = encode_srgb(values[:, :, colour])
    return np.ascontiguousarray(np.rint(values * 255.0).astype(np.uint8))


_png_thresholds: dict[bool, np.ndarray] = {}


def png_thresholds(srgb: bool = True) -> np.ndarray:
    """(255,) float32 T, increasing: the code :func:`png_codes` gives a float32 colour value x is the
    number of entries of T at or below x (T[k - 1] is the smallest float32 whose code is at least k;
    NaN and everything below T[0] are 0). A table lookup that a GPU makes from float32 values alone,
    with the host's own float64 encoding deciding every boundary (found by bisection on the float32
    bit patterns of [0, 1], which order as the values do)."""
    got = _png_thresholds.get(bool(srgb))
    if got is not None:
        return got

    def codes(bits: np.ndarray) -> np.ndarray:
        values = bits.astype(np.int32).view(np.float32).reshape(-1, 1, 1)
        return png_codes(values, srgb=srgb).reshape(-1).astype(np.int64)

    want = np.arange(1, 256, dtype=np.int64)
    lo = np.zeros(255, np.int64)  # code(lo) < k
    hi = np.full(255, int(np.array(1.0, np.float32).view(np.int32)), np.int64)  # code(hi) >= k
    while (hi - lo > 1).any():
        mid = (lo + hi) // 2
        up = codes(mid) >= want
        hi = np.where(up, mid, hi)
        lo = np.where(up, lo, mid)
    table = hi.astype(np.int32).view(np.float32)
    table.setflags(write=False)
    _png_thresholds[bool(srgb)] = table
    return table


# --------------------------------------------------------------------------- reading
def _open(path: Path) -> oiio.ImageInput:
    # Keep stored (unassociated) alpha: by default OIIO premultiplies PNG colour by alpha.
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise InputError(f"{path}: cannot read image: {oiio.geterror() or 'unknown OpenImageIO error'}")
    return inp


def read_image(path: str | os.PathLike, *, srgb_decode: bool = False) -> np.ndarray:
    """Read the first subimage of an image file.

    Returns (H, W, C) float32, row 0 the top of the image, the values as stored: float files
    as they are, 8/16-bit files scaled to 0..1 (a painted PNG map reads 128 as 128/255).
    ``srgb_decode`` converts the colour channels (not alpha) from sRGB to linear.
    Raises InputError naming the file and OpenImageIO's message when it cannot be read.
    """
    path = Path(path)
    inp = _open(path)
    try:
        spec = inp.spec()
        # 8/16-bit files are read as stored and scaled here, so that 128 reads as exactly
        # float32(128 / 255) (OIIO's own conversion multiplies by 1/255, off by an ulp)
        integer_max = {oiio.UINT8: 255.0, oiio.UINT16: 65535.0}.get(spec.format.basetype)
        if spec.channelformats:
            integer_max = None
        fmt = spec.format if integer_max else "float"
        pixels = inp.read_image(0, 0, 0, spec.nchannels, fmt)
        if pixels is None:
            raise InputError(f"{path}: cannot read image pixels: {inp.geterror() or oiio.geterror()}")
    finally:
        inp.close()
    pixels = np.asarray(pixels)
    pixels = (pixels / integer_max).astype(np.float32) if integer_max else pixels.astype(np.float32)
    if pixels.ndim == 2:  # defensive: some bindings drop a single channel axis
        pixels = pixels[:, :, None]
    pixels = np.ascontiguousarray(pixels.reshape(spec.height, spec.width, spec.nchannels))
    if srgb_decode:
        colour = _colour_channels(spec.nchannels)
        pixels[:, :, colour] = decode_srgb(pixels[:, :, colour]).astype(np.float32)
    return pixels


def read_channel_names(path: str | os.PathLike) -> tuple[str, ...]:
    """The channel names of an image file, in the order :func:`read_image` returns the channels."""
    path = Path(path)
    inp = _open(path)
    try:
        return tuple(inp.spec().channelnames)
    finally:
        inp.close()


def read_metadata(path: str | os.PathLike) -> dict[str, object]:
    """The header attributes of an image file, name -> value (str, int, float or tuple).

    Includes what OpenImageIO reports besides the caller's own (``compression``,
    ``oiio:ColorSpace``, ...). Raises InputError like :func:`read_image`.
    """
    path = Path(path)
    inp = _open(path)
    try:
        spec = inp.spec()
        return {attr.name: attr.value for attr in spec.extra_attribs}
    finally:
        inp.close()


# --------------------------------------------------------------------------- writing
def _channel_names(nchannels: int) -> tuple[str, ...]:
    return CHANNEL_NAMES.get(nchannels) or tuple(f"ch{i}" for i in range(nchannels))


def _write_oiio(tmp_path: Path, spec: oiio.ImageSpec, buffer: np.ndarray) -> None:
    """Write ``buffer`` (H, W, C) of the spec's format to ``tmp_path``; raise with OIIO's error."""
    out = oiio.ImageOutput.create(str(tmp_path))
    if out is None:
        raise HairtoolError(oiio.geterror() or "no OpenImageIO writer for this format")
    ok = out.open(str(tmp_path), spec) and out.write_image(buffer)
    error = "" if ok else (out.geterror() or oiio.geterror())
    closed = out.close()
    if not ok or not closed:
        raise HairtoolError(error or out.geterror() or oiio.geterror() or "OpenImageIO write failed")


def write_image(
    path: str | os.PathLike,
    pixels: np.ndarray,
    *,
    metadata: Mapping[str, str | float | int] | None = None,
    srgb: bool | None = None,
    channel_names: Sequence[str] | None = None,
) -> Path:
    """Write (H, W) or (H, W, C) pixels atomically; return the path written.

    ``.exr``: float32, linear, zip-compressed, ``metadata`` as header attributes
    (str -> string, int -> int, float -> float; OpenEXR ``float`` attributes are 32-bit, so
    a float reads back rounded to float32: pass a str for an exact value).
    ``.png``: 8-bit, C <= 4, values clamped to [0, 1], sRGB-encoded when ``srgb`` (the default
    for PNG; alpha is never encoded), otherwise written linear (tagged as linear): the codes of
    :func:`png_codes`; uint8 pixels are taken as those codes already (written as they are, tagged
    as ``srgb`` says); PNG keeps str metadata only (as text chunks).
    Channels are named Y (1), Y A (2), R G B (3), R G B A (4), ch0.. (more, EXR only), or
    ``channel_names`` (one distinct, non-empty name per channel; e.g. ``R G B A Z shadow`` for a
    render with depth and shadow AOVs; read them back with :func:`read_channel_names`).
    Rows go top to bottom (row 0 is the top of the image).
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in WRITE_FORMATS:
        raise UsageError(
            f"{path}: cannot write images of type '{ext}' (supported: {', '.join(WRITE_FORMATS)})"
        )
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.ndim != 3 or pixels.shape[0] < 1 or pixels.shape[1] < 1 or pixels.shape[2] < 1:
        raise ValueError(f"{path}: pixels must be (H, W) or (H, W, C) with H, W, C >= 1, got {pixels.shape}")
    if pixels.dtype.kind not in "biuf":
        raise ValueError(f"{path}: pixels must be numeric, got dtype {pixels.dtype}")
    height, width, nchannels = pixels.shape
    names = _channel_names(nchannels)
    if channel_names is not None:
        names = tuple(str(n) for n in channel_names)
        if len(names) != nchannels or len(set(names)) != nchannels or not all(names):
            raise ValueError(
                f"{path}: channel_names {list(names)} must be {nchannels} distinct non-empty names"
            )

    spec = oiio.ImageSpec(width, height, nchannels, WRITE_FORMATS[ext])
    spec.channelnames = names
    if channel_names is not None:  # named channels: tell OIIO which are alpha and depth
        spec.alpha_channel = names.index("A") if "A" in names else -1
        spec.z_channel = names.index("Z") if "Z" in names else -1
    spec.attribute("DateTime", "")  # no time stamp: same pixels and metadata give the same file
    if ext == ".exr":
        if srgb:
            raise UsageError(f"{path}: EXR images are written linear; srgb=True applies to PNG only")
        spec.attribute("compression", "zip")
        buffer = np.ascontiguousarray(pixels, dtype=np.float32)
    else:
        if nchannels > 4:
            raise ValueError(f"{path}: PNG holds at most 4 channels, got {nchannels}")
        encode = True if srgb is None else bool(srgb)
        if pixels.dtype == np.uint8:  # the codes themselves (png_codes', e.g. made on the GPU)
            buffer = np.ascontiguousarray(pixels)
        else:
            buffer = png_codes(pixels, srgb=encode)
        spec.attribute("oiio:ColorSpace", "sRGB" if encode else "linear")
        spec.attribute("oiio:UnassociatedAlpha", 1)  # write alpha as given, never un-premultiply
    for name, value in (metadata or {}).items():
        if isinstance(value, np.generic):  # numpy scalars (np.float32(...), np.int64(...))
            value = value.item()
        if isinstance(value, bool) or not isinstance(value, str | int | float):
            raise ValueError(
                f"{path}: metadata {name!r} must be str, int or float, got {type(value).__name__}"
            )
        if isinstance(value, int) and not -(2**31) <= value < 2**31:
            raise ValueError(f"{path}: metadata {name!r} = {value} does not fit a 32-bit int; pass it as str")
        spec.attribute(str(name), value)

    # Same folder (so os.replace is a rename), same extension (OIIO picks the format by it).
    tmp_path = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp{ext}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)  # a missing folder is made, as the USD writer does
        _write_oiio(tmp_path, spec, buffer)
        os.replace(tmp_path, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):  # e.g. the folder could not be made
            tmp_path.unlink(missing_ok=True)
        if isinstance(exc, OSError):  # a path the user gave: their mistake, exit 2
            raise UsageError(f"{path}: cannot write the image ({exc.strerror or exc})") from exc
        if isinstance(exc, HairtoolError):
            raise HairtoolError(f"{path}: cannot write image: {exc}") from exc
        raise
    return path
