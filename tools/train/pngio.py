"""Minimal PNG / PFM I/O (numpy + zlib only): 8/16-bit gray, RGB (and RGBA read), non-interlaced; one-channel PFM.

A file that cannot be read raises ImageError, whose message names the file and the fault; nothing is half-decoded."""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np


def _chunk(tag, data):
    c = struct.pack(">I", len(data)) + tag + data
    return c + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def _write(path, data):
    """Whole or not at all: a temporary file beside the target, renamed over it."""
    tmp = "%s.tmp%d" % (path, os.getpid())
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_png(path, arr):
    """arr: uint8 [H,W,3] / [H,W], or uint16 [H,W]."""
    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    if arr.dtype == np.uint8 and arr.ndim == 3 and arr.shape[2] == 3:
        ctype, depth, row = 2, 8, arr.reshape(h, w * 3)
    elif arr.dtype == np.uint8 and arr.ndim == 2:
        ctype, depth, row = 0, 8, arr
    elif arr.dtype == np.uint16 and arr.ndim == 2:
        ctype, depth, row = 0, 16, arr.astype(">u2").view(np.uint8).reshape(h, w * 2)
    else:
        raise ValueError("unsupported array %s %s" % (arr.dtype, arr.shape))
    # filter type 1 (Sub) per row compresses images noticeably better than type 0
    bpp = (3 if ctype == 2 else 1) * depth // 8
    r = row.astype(np.int16)
    sub = r.copy()
    sub[:, bpp:] = (r[:, bpp:] - r[:, :-bpp]) % 256
    raw = np.concatenate([np.ones((h, 1), np.uint8), sub.astype(np.uint8)], 1).tobytes()
    ihdr = struct.pack(">IIBBBBB", w, h, depth, ctype, 0, 0, 0)
    _write(path, b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw, 9))
           + _chunk(b"IEND", b""))


class ImageError(ValueError):
    """A PNG or PFM file that cannot be read; the message names the file and the fault."""

    def __init__(self, path, fault):
        super().__init__("%s: %s" % (path, fault))


def _read(path):
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise ImageError(path, "cannot be read (%s)" % (e.strerror or e)) from None


def read_png(path):
    """8/16-bit gray, RGB or RGBA, non-interlaced; returns [H,W] (gray) or [H,W,3] (alpha dropped), uint8/uint16.
    Every chunk's length and CRC is checked and the image data must decompress to exactly H rows."""
    data = _read(path)
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ImageError(path, "not a PNG file (no PNG signature)")
    pos, idat, hdr, ended = 8, [], None, False
    while pos < len(data):
        if pos + 12 > len(data):
            raise ImageError(path, "truncated: a chunk header at byte %d" % pos)
        n, tag = struct.unpack(">I4s", data[pos:pos + 8])
        if pos + 12 + n > len(data):
            raise ImageError(path, "truncated: chunk %r at byte %d wants %d bytes" % (tag.decode("latin-1"), pos, n))
        body = data[pos + 8:pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])
        if crc != zlib.crc32(tag + body) & 0xFFFFFFFF:
            raise ImageError(path, "corrupt: CRC mismatch in chunk %r at byte %d" % (tag.decode("latin-1"), pos))
        if hdr is None and tag != b"IHDR":
            raise ImageError(path, "the first chunk is %r, not IHDR" % tag.decode("latin-1"))
        if tag == b"IHDR":
            if n != 13:
                raise ImageError(path, "IHDR of %d bytes (13 expected)" % n)
            hdr = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            ended = True
            break
        pos += 12 + n
    if not ended:
        raise ImageError(path, "truncated: no IEND chunk")
    if not idat:
        raise ImageError(path, "no image data (IDAT)")
    w, h, depth, ctype, comp, filt, interlace = hdr
    if w == 0 or h == 0:
        raise ImageError(path, "empty image (%d x %d)" % (w, h))
    if ctype not in (0, 2, 6) or depth not in (8, 16):
        raise ImageError(path, "unsupported PNG (color type %d, bit depth %d): 8/16-bit gray, RGB or RGBA only"
                         % (ctype, depth))
    if interlace != 0 or comp != 0 or filt != 0:
        raise ImageError(path, "unsupported PNG (interlaced or unknown compression / filter method)")
    ch = {0: 1, 2: 3, 6: 4}[ctype]
    bpp = ch * depth // 8
    stride = w * bpp
    try:
        flat = zlib.decompress(b"".join(idat))
    except zlib.error as e:
        raise ImageError(path, "corrupt image data (%s)" % e) from None
    if len(flat) != h * (stride + 1):
        raise ImageError(path, "image data of %d bytes, %d x %d wants %d" % (len(flat), w, h, h * (stride + 1)))
    raw = np.frombuffer(flat, np.uint8).reshape(h, stride + 1)
    out = np.zeros((h, stride), np.uint8)
    prev = np.zeros(stride, np.int32)
    for y in range(h):
        ft, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        if ft == 0:
            cur = line
        elif ft == 1:
            cur = (np.cumsum(line.reshape(-1, bpp), axis=0) % 256).reshape(-1)
        elif ft == 2:
            cur = (line + prev) % 256
        elif ft in (3, 4):
            cur = np.zeros(stride, np.int32)
            for x in range(stride):  # slow path (Average / Paeth), fine for small files
                a = cur[x - bpp] if x >= bpp else 0
                b = prev[x]
                c = prev[x - bpp] if x >= bpp else 0
                if ft == 3:
                    p = (a + b) // 2
                else:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                cur[x] = (line[x] + p) % 256
        else:
            raise ImageError(path, "corrupt: filter type %d in row %d" % (ft, y))
        out[y] = cur
        prev = cur
    if depth == 16:
        img = out.view(">u2").astype(np.uint16).reshape(h, w, ch)
    else:
        img = out.reshape(h, w, ch)
    return img[..., 0] if ch == 1 else img[..., :3]


def write_pfm(path, disp):
    """Little-endian grayscale PFM (Middlebury): rows stored bottom-to-top."""
    d = np.asarray(disp, np.float32)
    if d.ndim != 2:
        raise ValueError("write_pfm: [H,W] expected, got %s" % (d.shape,))
    body = np.ascontiguousarray(d[::-1]).astype("<f4").tobytes()
    _write(path, b"Pf\n%d %d\n-1.0\n" % (d.shape[1], d.shape[0]) + body)


def read_pfm(path):
    """A one-channel PFM ("Pf"), rows bottom-to-top as stored, returned top row first, float32, values as stored
    (inf included: Middlebury marks unknown pixels so). The header and the size of the data are checked."""
    data = _read(path)
    if data[:2] not in (b"Pf", b"PF") or data[2:3] not in (b"\n", b"\r", b" ", b"\t"):
        raise ImageError(path, "not a PFM file (no Pf header)")
    lines, pos = [], 0
    for _ in range(3):  # "Pf", "W H", scale: three whitespace-ended header lines
        end = data.find(b"\n", pos)
        if end < 0 or end - pos > 64:
            raise ImageError(path, "bad PFM header (not three lines)")
        lines.append(data[pos:end].strip())
        pos = end + 1
    if lines[0] == b"PF":
        raise ImageError(path, "a three-channel PFM (PF); one channel (Pf) expected")
    try:
        w, h = map(int, lines[1].split())
        scale = float(lines[2])
    except ValueError:
        raise ImageError(path, "bad PFM header (size %r, scale %r)" % (lines[1].decode("latin-1"),
                                                                       lines[2].decode("latin-1"))) from None
    if w <= 0 or h <= 0 or scale == 0 or not np.isfinite(scale):
        raise ImageError(path, "bad PFM header (%d x %d, scale %r)" % (w, h, scale))
    if len(data) - pos != 4 * w * h:
        raise ImageError(path, "%d bytes of data, %d x %d wants %d" % (len(data) - pos, w, h, 4 * w * h))
    d = np.frombuffer(data, "<f4" if scale < 0 else ">f4", count=w * h, offset=pos).reshape(h, w)
    return d[::-1].astype(np.float32)
