"""Minimal PNG / PFM I/O (numpy + zlib only): 8-bit RGB, 8/16-bit grayscale, non-interlaced."""

from __future__ import annotations

import struct
import zlib

import numpy as np


def _chunk(tag, data):
    c = struct.pack(">I", len(data)) + tag + data
    return c + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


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
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw, 9))
                + _chunk(b"IEND", b""))


def read_png(path):
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    pos, idat = 8, b""
    while pos < len(data):
        n, tag = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if tag == b"IHDR":
            w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert interlace == 0 and ctype in (0, 2, 6) and depth in (8, 16), (ctype, depth)
        elif tag == b"IDAT":
            idat += body
        pos += 12 + n
    ch = {0: 1, 2: 3, 6: 4}[ctype]
    bpp = ch * depth // 8
    stride = w * bpp
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, stride + 1)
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
        else:
            cur = np.zeros(stride, np.int32)
            for x in range(stride):  # slow path (Avg/Paeth), fine for small files
                a = cur[x - bpp] if x >= bpp else 0
                b = prev[x]
                c = prev[x - bpp] if x >= bpp else 0
                if ft == 1:
                    p = a
                elif ft == 3:
                    p = (a + b) // 2
                else:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                cur[x] = (line[x] + p) % 256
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
    with open(path, "wb") as f:
        f.write(b"Pf\n%d %d\n-1.0\n" % (d.shape[1], d.shape[0]))
        f.write(np.ascontiguousarray(d[::-1]).astype("<f4").tobytes())


def read_pfm(path):
    with open(path, "rb") as f:
        assert f.readline().strip() == b"Pf"
        w, h = map(int, f.readline().split())
        scale = float(f.readline())
        d = np.frombuffer(f.read(), "<f4" if scale < 0 else ">f4").reshape(h, w)
    return d[::-1].copy()
