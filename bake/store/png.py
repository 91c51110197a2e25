# SPDX-License-Identifier: GPL-3.0-or-later
"""An 8-bit RGBA PNG file in memory (numpy and zlib only): what a light map's 8-bit atlas is packed into the .blend as.

:func:`encode` writes a PNG of ``(h, w, 4)`` uint8 codes: IHDR (8 bits, color type 6: RGBA, no interlace), one IDAT,
IEND, and no gAMA, sRGB or iCCP chunk (the codes are data, read as they are). Every row is stored with the Paeth
filter (light-map tiles are smooth, so a neighbour predicts a byte well): on the room's eight 8-bit atlases (7.6 M
pixels) 7.025 MB against 7.001 MB for the PNG specification's per-row choice among the five filters (the smallest
sum of magnitudes), in a fifth of its time (0.25 s against 1.26 s, one thread). Rows from the top as the file
stores them (Blender's pixel row 0, the bottom, is the file's last row).
"""

import struct
import zlib

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_BPP = 4                        # bytes per pixel (RGBA, 8 bits)


def _chunk(kind, data):
    body = kind + data
    return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)


def _paeth(a, b, c):
    """The Paeth predictor of each byte from its left (a), upper (b) and upper-left (c) neighbours."""
    a, b, c = (x.astype(np.int16) for x in (a, b, c))
    p = a + b - c
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c)).astype(np.uint8)


PAETH = 4                       # the PNG filter type every row is stored with


def filter_rows(rows):
    """(h, 1 + row bytes) uint8: every row of ``rows`` (h, row bytes) Paeth-filtered, its filter type byte first."""
    rows = np.asarray(rows, dtype=np.uint8)
    up = np.vstack([np.zeros_like(rows[:1]), rows[:-1]])
    left = np.hstack([np.zeros_like(rows[:, :_BPP]), rows[:, :-_BPP]])
    up_left = np.hstack([np.zeros_like(up[:, :_BPP]), up[:, :-_BPP]])
    out = np.empty((rows.shape[0], rows.shape[1] + 1), dtype=np.uint8)
    out[:, 0] = PAETH
    np.subtract(rows, _paeth(left, up, up_left), out=out[:, 1:])    # uint8 arithmetic wraps modulo 256, as PNG does
    return out


LEVEL = 6                       # zlib level: the demo's 8-bit atlases 5.70 MB in 0.38 s, at 9 5.66 MB in 1.47 s


def encode(codes, level=LEVEL):
    """The bytes of an 8-bit RGBA PNG file of ``codes`` (h, w, 4) uint8, row 0 at the bottom (Blender's order)."""
    codes = np.asarray(codes)
    if codes.dtype != np.uint8 or codes.ndim != 3 or codes.shape[2] != _BPP:
        raise ValueError(f"png.encode wants (h, w, 4) uint8 codes, not {codes.dtype} {codes.shape}")
    height, width = codes.shape[:2]
    rows = np.ascontiguousarray(codes[::-1]).reshape(height, width * _BPP)    # the file's first row is the top
    header = struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)
    return (_SIGNATURE + _chunk(b"IHDR", header) +
            _chunk(b"IDAT", zlib.compress(filter_rows(rows).tobytes(), level)) + _chunk(b"IEND", b""))
