"""tools/train/pngio.py, the one PNG / PFM reader and writer of the tools (training, evaluation, benches): round
trips, agreement with the engine's own decoder on the repository's images, and a clear error for every bad file."""

import importlib.util
import struct
import zlib

import numpy as np
import pytest

import ccvnorm
from conftest import ROOT

_spec = importlib.util.spec_from_file_location("pngio", ROOT / "tools" / "train" / "pngio.py")
pngio = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pngio)


def test_png_round_trip(tmp_path):
    rng = np.random.default_rng(11)
    for a in (rng.integers(0, 256, (37, 53, 3), dtype=np.uint8), rng.integers(0, 256, (5, 1), dtype=np.uint8),
              rng.integers(0, 65536, (19, 23), dtype=np.uint16)):
        p = tmp_path / "a.png"
        pngio.write_png(p, a)
        b = pngio.read_png(p)
        assert b.dtype == a.dtype and np.array_equal(a, b)
    assert [f.name for f in tmp_path.iterdir()] == ["a.png"]  # no temporary file left beside it
    with pytest.raises(ValueError, match="unsupported array"):
        pngio.write_png(tmp_path / "b.png", np.zeros((4, 4), np.float32))
    assert not (tmp_path / "b.png").exists()


def _filter(a, fts, bpp):
    """Rows of the bytes `a` [H, stride], row y encoded with PNG filter fts[y] (the specification's predictors)."""
    h, stride = a.shape
    a = a.astype(np.int32)
    out = np.zeros((h, stride + 1), np.uint8)
    for y in range(h):
        ft = fts[y]
        prev = a[y - 1] if y else np.zeros(stride, np.int32)
        for x in range(stride):
            left = a[y, x - bpp] if x >= bpp else 0
            up, ul = prev[x], (prev[x - bpp] if x >= bpp else 0)
            if ft == 4:
                p = left + up - ul
                pa, pb, pc = abs(p - left), abs(p - up), abs(p - ul)
                pred = left if pa <= pb and pa <= pc else (up if pb <= pc else ul)
            else:
                pred = [0, left, up, (left + up) // 2][ft]
            out[y, x + 1] = (a[y, x] - pred) % 256
        out[y, 0] = ft
    return out


@pytest.mark.parametrize("ctype, depth", [(2, 8), (0, 16), (6, 8)])
def test_png_every_filter_type(tmp_path, ctype, depth):
    rng = np.random.default_rng(ctype + depth)
    ch = {0: 1, 2: 3, 6: 4}[ctype]
    h, w = 10, 7
    img = rng.integers(0, 256 ** (depth // 8), (h, w, ch)).astype(np.uint16 if depth == 16 else np.uint8)
    rows = img.astype(">u2").view(np.uint8) if depth == 16 else img
    rows = rows.reshape(h, -1)
    bpp = ch * depth // 8
    # each row with its own filter: 0..4 twice over; the data split over two IDAT chunks
    z = zlib.compress(_filter(rows, [y % 5 for y in range(h)], bpp).tobytes())
    p = tmp_path / "f.png"
    p.write_bytes(_png([(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, ctype, 0, 0, 0)),
                        (b"IDAT", z[:7]), (b"IDAT", z[7:]), (b"IEND", b"")]))
    got = pngio.read_png(p)
    want = img[..., 0] if ch == 1 else img[..., :3]
    assert got.dtype == want.dtype and np.array_equal(got, want)


def test_png_agrees_with_the_engine_decoder():
    # the repository's images were written by other encoders (other filters, several IDAT chunks)
    for d in ("kitti", "middlebury-motorcycle", "middlebury-aloe"):
        left = ROOT / "data" / d / "left.png"
        a = pngio.read_png(left)
        assert a.ndim == 3 and a.dtype == np.uint8
        rgb = ccvnorm.read_rgb(left)
        want = rgb if rgb.shape[-1] == 3 else np.moveaxis(rgb, 0, -1)
        assert np.abs(a / 255.0 - want).max() < 1e-6, d
    for p in (ROOT / "data" / "kitti" / "lidar_disp.png", ROOT / "data" / "middlebury-aloe" / "disp_gt.png"):
        a = pngio.read_png(p)
        assert a.dtype == np.uint16
        assert np.array_equal(a / np.float32(256), ccvnorm.read_kitti_png(p)), p


def test_pfm_round_trip_and_middlebury(tmp_path):
    rng = np.random.default_rng(5)
    a = rng.standard_normal((13, 29)).astype(np.float32)
    a[0, 0] = np.inf
    p = tmp_path / "d.pfm"
    pngio.write_pfm(p, a)
    b = pngio.read_pfm(p)
    assert b.dtype == np.float32 and np.array_equal(a, b)
    # big-endian (positive scale), as other writers store it
    p.write_bytes(b"Pf\n29 13\n1.0\n" + np.ascontiguousarray(a[::-1]).astype(">f4").tobytes())
    assert np.array_equal(pngio.read_pfm(p), a)
    # Motorcycle's ground truth: the PFM and the 16-bit PNG made from it agree where both are known
    d = ROOT / "data" / "middlebury-motorcycle"
    pfm, png = pngio.read_pfm(d / "disp_gt.pfm"), pngio.read_png(d / "disp_gt.png") / 256.0
    assert pfm.shape == png.shape
    k = np.isfinite(pfm) & (png > 0)
    assert k.mean() > 0.8 and np.abs(pfm[k] - png[k]).max() <= 0.5 / 256 + 1e-4


def _png(tags):
    out = b"\x89PNG\r\n\x1a\n"
    for tag, body in tags:
        out += struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)
    return out


GOOD_IHDR = struct.pack(">IIBBBBB", 4, 2, 8, 0, 0, 0, 0)
GOOD_IDAT = zlib.compress(b"\x00" * 10)


@pytest.mark.parametrize("data, fault", [
    (b"", "no PNG signature"),
    (b"GIF89a....", "no PNG signature"),
    (_png([(b"IHDR", GOOD_IHDR), (b"IDAT", GOOD_IDAT), (b"IEND", b"")])[:-6], "truncated"),
    (_png([(b"IHDR", GOOD_IHDR), (b"IDAT", GOOD_IDAT)]), "no IEND"),
    (_png([(b"IHDR", GOOD_IHDR), (b"IEND", b"")]), "no image data"),
    (_png([(b"IDAT", GOOD_IDAT), (b"IEND", b"")]), "not IHDR"),
    (_png([(b"IHDR", struct.pack(">IIBBBBB", 4, 2, 8, 3, 0, 0, 0)), (b"IDAT", GOOD_IDAT), (b"IEND", b"")]),
     "color type 3"),
    (_png([(b"IHDR", struct.pack(">IIBBBBB", 4, 2, 8, 0, 0, 0, 1)), (b"IDAT", GOOD_IDAT), (b"IEND", b"")]),
     "interlaced"),
    (_png([(b"IHDR", GOOD_IHDR), (b"IDAT", GOOD_IDAT[:-3]), (b"IEND", b"")]), "corrupt image data"),
    (_png([(b"IHDR", GOOD_IHDR), (b"IDAT", zlib.compress(b"\x00" * 5)), (b"IEND", b"")]), "image data of 5 bytes"),
    (_png([(b"IHDR", GOOD_IHDR), (b"IDAT", zlib.compress(b"\x00" * 5 + b"\x07" + b"\x00" * 4)),
           (b"IEND", b"")]), "filter type 7 in row 1"),
])
def test_png_bad_files(tmp_path, data, fault):
    p = tmp_path / "bad.png"
    p.write_bytes(data)
    with pytest.raises(pngio.ImageError, match="bad.png: .*" + fault):
        pngio.read_png(p)


def test_png_crc(tmp_path):
    data = bytearray(_png([(b"IHDR", GOOD_IHDR), (b"IDAT", GOOD_IDAT), (b"IEND", b"")]))
    data[8 + 25 + 8 + 2] ^= 1  # a byte of the IDAT chunk's data (after the signature, IHDR, length and tag)
    p = tmp_path / "flip.png"
    p.write_bytes(bytes(data))
    with pytest.raises(pngio.ImageError, match="flip.png: corrupt: CRC mismatch in chunk 'IDAT'"):
        pngio.read_png(p)
    with pytest.raises(pngio.ImageError, match="missing.png: cannot be read"):
        pngio.read_png(tmp_path / "missing.png")


@pytest.mark.parametrize("data, fault", [
    (b"", "not a PFM file"),
    (b"\x89PNG\r\n\x1a\n", "not a PFM file"),
    (b"P6\n4 2\n255\n" + b"\x00" * 24, "not a PFM file"),
    (b"Pf\n4 2", "not three lines"),
    (b"PF\n4 2\n-1.0\n" + b"\x00" * 96, "three-channel"),
    (b"Pf\nfour 2\n-1.0\n" + b"\x00" * 32, "bad PFM header"),
    (b"Pf\n4 2\n0\n" + b"\x00" * 32, "bad PFM header"),
    (b"Pf\n4 2\n-1.0\n" + b"\x00" * 31, "31 bytes of data, 4 x 2 wants 32"),
    (b"Pf\n4 2\n-1.0\n" + b"\x00" * 33, "33 bytes of data"),
])
def test_pfm_bad_files(tmp_path, data, fault):
    p = tmp_path / "bad.pfm"
    p.write_bytes(data)
    with pytest.raises(pngio.ImageError, match="bad.pfm: .*" + fault):
        pngio.read_pfm(p)
