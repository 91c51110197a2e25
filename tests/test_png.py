"""The 8-bit PNG writer (``bake.store.png``) against independent readers, and the 8-bit tiles' quantisation
(``bake.store.images.quantise`` / ``dequantise``, ``Split``): round trips within half a step."""

import struct
import unittest
import zlib

import numpy as np

import harness


def png():
    return harness.addon_module("bake.store.png")


def images():
    return harness.addon_module("bake.store.images")


def read_png(data):
    """(h, w, 4) uint8 rows from the top, and the filter type of each row, of an 8-bit RGBA PNG: an independent
    reader (chunks and CRCs with struct and zlib, the five filters undone byte by byte as the PNG specification
    writes them)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    at, chunks = 8, []
    while at < len(data):
        n, = struct.unpack(">I", data[at:at + 4])
        kind, body = data[at + 4:at + 8], data[at + 8:at + 8 + n]
        crc, = struct.unpack(">I", data[at + 8 + n:at + 12 + n])
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF, kind
        chunks.append((kind, body))
        at += 12 + n
    assert [k for k, _ in chunks][0] == b"IHDR" and chunks[-1][0] == b"IEND"
    w, h, depth, color, comp, filt, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    assert (depth, color, comp, filt, interlace) == (8, 6, 0, 0, 0)
    raw = zlib.decompress(b"".join(b for k, b in chunks if k == b"IDAT"))
    stride = 4 * w
    assert len(raw) == h * (stride + 1)
    out, kinds, prev = [], [], bytearray(stride)
    for y in range(h):
        kind, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - 4] if i >= 4 else 0
            b = prev[i]
            c = prev[i - 4] if i >= 4 else 0
            if kind == 1:
                line[i] = (line[i] + a) % 256
            elif kind == 2:
                line[i] = (line[i] + b) % 256
            elif kind == 3:
                line[i] = (line[i] + (a + b) // 2) % 256
            elif kind == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) % 256
            else:
                assert kind == 0, kind
        out.append(bytes(line))
        kinds.append(kind)
        prev = line
    return np.frombuffer(b"".join(out), dtype=np.uint8).reshape(h, w, 4), kinds


def smooth_codes(h=37, w=53, seed=3):
    """A smooth 8-bit RGBA picture with a sharp step and a little noise: what a light-map tile looks like."""
    y, x = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    rng = np.random.default_rng(seed)
    f = np.stack([128 + 100 * np.sin(3 * x + 2 * y), 60 * x * y, 200 * (x > 0.6), 255 * y], axis=-1)
    return np.clip(np.rint(f + rng.uniform(-2, 2, f.shape)), 0, 255).astype(np.uint8)


class PngWriterTest(unittest.TestCase):

    def test_independent_reader_round_trip(self):
        for codes in (smooth_codes(), np.random.default_rng(1).integers(0, 256, (9, 7, 4)).astype(np.uint8),
                      np.zeros((1, 1, 4), np.uint8), np.full((3, 5, 4), 255, np.uint8)):
            with self.subTest(shape=codes.shape):
                rows, kinds = read_png(png().encode(codes))
                np.testing.assert_array_equal(rows[::-1], codes)      # file rows from the top, Blender's from the bottom
                self.assertEqual(len(kinds), codes.shape[0])

    def test_rows_paeth_filtered(self):
        """Every row Paeth-filtered (undone by the independent reader above), and the file of smooth data smaller
        than its raw bytes compressed at zlib's best."""
        codes = smooth_codes(64, 64)
        data = png().encode(codes)
        _rows, kinds = read_png(data)
        self.assertEqual(set(kinds), {4})
        unfiltered = len(zlib.compress(np.ascontiguousarray(codes[::-1]).tobytes(), 9))
        self.assertLess(len(data), 0.8 * unfiltered)

    def test_bad_input(self):
        with self.assertRaises(ValueError):
            png().encode(np.zeros((4, 4, 3), np.uint8))
        with self.assertRaises(ValueError):
            png().encode(np.zeros((4, 4, 4), np.float32))


class PngInBlenderTest(unittest.TestCase):
    """Blender reads the packed PNG as the codes: pixels == code / 255 exactly, after a save and a reopen too."""

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()

    def test_blender_reads_the_codes(self):
        bpy = harness.import_bpy()
        harness.reset()
        codes = smooth_codes(24, 40)
        img = images().new_byte_image(bpy, "codes", (40, 24), codes.reshape(-1, 4), "codes")
        self.assertEqual((tuple(img.size), img.is_float, img.file_format, img.source), ((40, 24), False, 'PNG', 'FILE'))
        self.assertEqual((img.colorspace_settings.name, img.alpha_mode), ('Non-Color', 'CHANNEL_PACKED'))
        self.assertTrue(img.filepath_raw.endswith("codes.png"))
        want = (codes.reshape(-1, 4).astype(np.float32) * np.float32(1 / 255))
        np.testing.assert_array_equal(images().image_pixels(img), want)
        self.assertEqual(img.packed_file.size, len(png().encode(codes)))
        path = harness.tmp_path("png_reopen.blend")
        bpy.ops.wm.save_as_mainfile(filepath=path)
        bpy.ops.wm.open_mainfile(filepath=path)
        np.testing.assert_array_equal(images().image_pixels(bpy.data.images["codes"]), want)


class QuantiseTest(unittest.TestCase):

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()

    def values(self, n=500, tiles=6, seed=2):
        rng = np.random.default_rng(seed)
        v = rng.normal(size=(n, tiles, 4)) * rng.uniform(1e-4, 3, (tiles, 4)) + rng.normal(size=(tiles, 4))
        v[:, 0, 3] = 0.0                                              # a zero-padded channel
        v[:, 1, 2] = 0.25                                             # a constant one
        v[::7, 2, 1] = 0.0                                            # exact zeros at a channel's minimum
        v[:, 2, 1] = np.abs(v[:, 2, 1])
        return v.astype(np.float32)

    def test_within_half_a_step(self):
        v = self.values()
        codes, scale, offset = images().quantise(v, dither=False)
        self.assertEqual((codes.dtype, codes.shape, scale.shape), (np.uint8, v.shape, (6, 4)))
        dec = images().dequantise(codes, scale, offset)
        step = scale / 255
        err = np.abs(dec - v)
        self.assertTrue(np.all(err <= 0.5 * step * (1 + 1e-4) + 1e-6 * np.abs(v).max(axis=0)))
        self.assertGreater(float(err.max()), 0.1 * float(step.max()))      # there is a quantisation to measure
        np.testing.assert_array_equal(dec.min(axis=0), v.min(axis=0))      # each channel's minimum is exact
        np.testing.assert_array_equal(dec[::7, 2, 1], 0.0)                 # ... so its zeros are zeros
        np.testing.assert_array_equal(dec[:, 0, 3], 0.0)
        np.testing.assert_array_equal(dec[:, 1, 2], np.float32(0.25))
        self.assertTrue(np.all(codes.max(axis=0)[scale > 0] == 255))

    def test_dither_within_a_step_and_seeded(self):
        v = self.values()
        codes, scale, offset = images().quantise(v, dither=True, seed=4)
        err = np.abs(images().dequantise(codes, scale, offset) - v)
        self.assertTrue(np.all(err <= scale / 255 * (1 + 1e-4) + 1e-6 * np.abs(v).max(axis=0)))
        np.testing.assert_array_equal(codes, images().quantise(v, dither=True, seed=4)[0])
        self.assertFalse(np.array_equal(codes, images().quantise(v, dither=True, seed=5)[0]))
        # A slow ramp: rounded, its error is a staircase (runs of one sign); dithered, noise with no mean.
        ramp = np.linspace(0, 1, 200000, dtype=np.float32).reshape(-1, 1, 1).repeat(4, axis=2)    # 784 a step
        for dither, most in ((False, 0.5), (True, 0.3)):
            c, s, o = images().quantise(ramp, dither=dither, seed=1)
            e = (images().dequantise(c, s, o) - ramp)[:, 0, 0] / (s[0, 0] / 255)
            local = np.convolve(e, np.ones(100) / 100, mode='valid')        # the error's mean over 100 values
            self.assertLess(float(np.abs(local).max()), most)
            if not dither:
                self.assertGreater(float(np.abs(local).max()), 0.4)        # bands without dither

    def test_tiles_split(self):
        """Order 8 RGB with 4 suns: 204 values, 51 tiles; half floats for each channel's bands 0-1 (tiles 0, 16, 32)
        and the suns' (48-50), 8 bits for the other 45. Odd orders straddle channels: a tile holding any band 0-1
        value stays half."""
        im = images()
        byte = im.byte_tiles(8, 3, 204)
        self.assertEqual(sorted(set(range(51)) - set(byte)), [0, 16, 32, 48, 49, 50])
        self.assertEqual(im.byte_tiles(3, 1, 9), (1, 2))                    # the last tile: value 8 and padding
        self.assertEqual(im.byte_tiles(3, 1, 10), (1,))                      # ... or value 8 and a sun's
        self.assertEqual(im.byte_tiles(2, 3, 12), ())                        # order 2: no band 2
        self.assertEqual(im.byte_tiles(3, 3, 27), (1, 6))       # channels at 0, 9, 18: tiles 2-5 hold bands 0-1 of 1, 2

    def test_split_pack_round_trip(self):
        im = images()
        R, K = 12, 204
        rng = np.random.default_rng(7)
        values = (rng.normal(size=(R * R, K)) * np.geomspace(1, 1e-3, K)).astype(np.float32)
        split = im.Split.plan(R, im.image_count(K), im.byte_tiles(8, 3, K))
        pixels, scale, offset = split.pack(values)
        self.assertEqual((split.image_count, split.half.tiles, split.byte.tiles), (2, 6, 45))
        self.assertEqual([p.dtype for p in pixels], [np.float32, np.uint8])
        for i, p in enumerate(pixels):
            self.assertEqual(len(p), np.prod(split.image_size(i)))
        floats = [p if not split.is_byte(i) else p.astype(np.float32) * np.float32(1 / 255)
                  for i, p in enumerate(pixels)]
        back = split.unpack(floats, scale, offset)[:, :K].reshape(R * R, -1, 4)
        want = values.reshape(R * R, -1, 4)
        half = list(split.half_tiles)
        np.testing.assert_array_equal(back[:, half], want[:, half])                 # the half tiles: as packed
        step = (scale / 255)[None]
        err = np.abs(back[:, list(split.byte_tiles)] - want[:, list(split.byte_tiles)])
        self.assertTrue(np.all(err <= 0.5 * step * (1 + 1e-4) + 1e-7))
        # Each tile's own scale: the small high-band tiles keep their relative precision.
        rel = err.max(axis=0) / np.abs(want[:, list(split.byte_tiles)]).max(axis=0)
        self.assertLess(float(rel.max()), 0.01)
        # tile_lookup: a byte tile sits in the 8-bit image (index 1), a half one in the first.
        self.assertEqual(split.tile_lookup(1)[0], 1)
        self.assertEqual(split.tile_lookup(16)[0], 0)


if __name__ == "__main__":
    unittest.main()
