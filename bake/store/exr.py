# SPDX-License-Identifier: GPL-3.0-or-later
"""A half-float OpenEXR file in memory (numpy and zlib only): what light-map atlases are packed into the .blend as.

Blender packs a float image it made itself as an uncompressed 32-bit OpenEXR; the transfer needs neither the
precision (half floats keep 11 bits: about 5e-4 relative, far under a bake's error) nor the zeros and repeated
gutters of an atlas uncompressed. :func:`encode` writes a scanline OpenEXR 2 file, channels A, B, G, R as HALF,
ZIP compression (16 lines per block, OpenEXR's byte interleave and delta predictor), rows from the top as the file
format stores them (Blender's pixel row 0, the bottom, is the file's last line).
"""

import struct
import zlib

import numpy as np

_LINES = 16                     # scanlines per ZIP block
_HALF, _ZIP = 1, 3


def _attribute(name, kind, value):
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value


def _header(width, height):
    chlist = b"".join(c.encode() + b"\0" + struct.pack("<iB3xii", _HALF, 0, 1, 1) for c in "ABGR") + b"\0"
    box = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    return (b"\x76\x2f\x31\x01" + struct.pack("<i", 2) +
            _attribute("channels", "chlist", chlist) + _attribute("compression", "compression", bytes([_ZIP])) +
            _attribute("dataWindow", "box2i", box) + _attribute("displayWindow", "box2i", box) +
            _attribute("lineOrder", "lineOrder", b"\0") + _attribute("pixelAspectRatio", "float", struct.pack("<f", 1)) +
            _attribute("screenWindowCenter", "v2f", struct.pack("<ff", 0, 0)) +
            _attribute("screenWindowWidth", "float", struct.pack("<f", 1)) + b"\0")


def _zip(raw):
    """OpenEXR's ZIP block: even bytes then odd bytes, each byte stored as its difference to the one before."""
    b = np.frombuffer(raw, dtype=np.uint8)
    t = np.concatenate([b[0::2], b[1::2]]).astype(np.int16)
    t[1:] = (np.diff(t) + 128 + 256) % 256
    packed = zlib.compress(t.astype(np.uint8).tobytes(), 6)
    return packed if len(packed) < len(raw) else raw


def encode(rgba):
    """The bytes of a half-float ZIP OpenEXR file of ``rgba`` (h, w, 4), row 0 at the bottom (Blender's order)."""
    rgba = np.asarray(rgba, dtype=np.float32)
    height, width = rgba.shape[:2]
    lines = rgba[::-1].astype("<f2")                      # the file's first line is the top
    planes = np.stack([lines[..., c] for c in (3, 2, 1, 0)], axis=1)     # per line: A, B, G, R channel planes
    blocks = [struct.pack("<i", y) + struct.pack("<i", len(data)) + data
              for y, data in ((y, _zip(planes[y:y + _LINES].tobytes())) for y in range(0, height, _LINES))]
    head = _header(width, height)
    offsets, at = [], len(head) + 8 * len(blocks)
    for blk in blocks:
        offsets.append(at)
        at += len(blk)
    return head + struct.pack(f"<{len(offsets)}Q", *offsets) + b"".join(blocks)
