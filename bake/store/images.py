# SPDX-License-Identifier: GPL-3.0-or-later
"""Light-map storage: per-texel transfer in two atlas images per object (half floats and 8 bits), packed into the
.blend file.

Layout ``texel-atlas-v3``
-------------------------
Per texel the same flat vector of K values as the vertex store (``bake.store.vertex_store``, layout ``flat4-v1``: K = n*n
scalar or 3*n*n RGB channel-major, then ``channels`` values per split sun and local lamp), four values per RGBA
*tile*: tile j holds values 4j..4j+3 as R, G, B, A (the last one zero-padded). Every tile is a resolution x resolution
map over the UV map. The tiles are split in two atlases (:class:`Split`, :func:`byte_tiles`):

- the **half-float** atlas "<object name> PRT atlas": the tiles holding any value of a channel's bands 0 and 1
  (coefficients 0-3: most of the energy and the directional part), of a split sun or lamp (sharp shadow edges), or
  every tile of an order-1 or 2 bake; packed as half-float ZIP OpenEXR (``bake.store.exr``: relative precision 2^-11);
- the **8-bit** atlas "<object name> PRT atlas 8-bit": the tiles all of whose values are coefficients of band 2 or
  higher (45 of the 51 tiles of order 8 RGB with 4 suns), each channel of each tile coded as value = code / 255 *
  scale + offset with offset its minimum (exact: often 0) and scale its range (:func:`quantise`: within half a
  step, no dither by default); packed as an 8-bit RGBA PNG (``bake.store.png``). On the demo room (order 8 RGB, 4 suns)
  the atlases took 16.4 MB as half floats and 7.2 MB so, and the lighting at 'afternoon' moved by 0.021% (relative
  RMS over the texels; 0.24% on the worst object); dithered, 8.0 MB and 0.030%.

A light map with split suns also holds its **sun edges** (``bake.transfer.sunedges``): signed corrections at ``edge_factor``
(4) times the resolution, four suns per RGBA tile, coded in 8 bits so that zero is exact (:func:`quantise_signed`),
in an atlas of their own stacked above the 8-bit atlas in its image (or in an 8-bit image of their own when the
bake has no 8-bit tiles): no extra sampler (:class:`Split`).

In each atlas the tiles sit side by side in ``cols`` x ``rows`` cells of ``resolution + 2 * gutter`` texels, the
k-th tile of the atlas in cell (k % cols, k // cols) counted from the bottom left (a second image " 2" only when a
side would pass ``MAX_SIDE``). The gutter repeats the tile's edge texels (:class:`Atlas`), so Linear filtering,
mipmaps and anisotropic lookups a few texels wide never mix two tiles: Eevee samples every Image Texture node that
reads one image through one texture sampler, so an object's light map costs two of the GPU's samplers
(``schema.PRT_MAX_SAMPLERS``) however many coefficients it holds (it cost one per four values before the atlas: 51
at order 8 RGB with 4 suns). Images are Non-Color (no color management, signed values kept), alpha
``CHANNEL_PACKED`` (alpha is data, never premultiplied), packed into the .blend with a fake user (nothing is written
outside the .blend). Pixel row 0 is v = 0. The material decodes the 8-bit tiles after their lookups
(``shading._decoded``), :func:`read_transfer` as the material does.

``mesh["prt"]`` holds the metadata like a vertex bake, with layout ``texel-atlas-v3``, target ``TEXELS``,
resolution, uv_map, images (names: the half-float atlas's, then the 8-bit one's), tiles (all), gutter, cols, rows
(the half-float atlas), byte_tiles (the tiles in the 8-bit atlas, in order), byte_cols, byte_rows, byte_scale and
byte_offset (4 per 8-bit tile: R, G, B, A), dither, texels (covered texels), invalid_filled (texels filled from
neighbours), count (= tiles), and edge_factor, edge_tiles, edge_cols, edge_rows, edge_scale, edge_offset (0 and
empty without sun edges). Bakes of the earlier layouts are still read and shaded: ``texel-atlas-v2`` (every tile
in the half-float atlas: no byte_* fields) and ``texel4-v1`` (one image per tile, no gutter: an atlas of one cell
per image).

Writing is all or nothing (:func:`commit`): every new image is made under a temporary name first; only when all exist
are the old images removed and the new ones renamed, then the metadata written. A failure removes the new images and
leaves every old image and mesh as it was.
"""

import os
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .. import schema
from ..errors import BakeError
from . import exr, png

LAYOUT = "texel-atlas-v3"
LAYOUT_V2 = "texel-atlas-v2"         # one half-float atlas of every tile (read and shaded)
LAYOUTS = (LAYOUT, LAYOUT_V2, "texel4-v1")      # read: v3, v2, and one image per tile (files from before the atlas)
BYTE_SUFFIX = " 8-bit"               # the 8-bit atlas: "<object> PRT atlas 8-bit"
DITHER = False                       # uniform noise of one step before rounding to 8 bits (see quantise)
GUTTER = 4                           # texels of repeated edge around each tile (mip levels 0-2 stay in the tile)
MAX_SIDE = 16384                     # the largest texture side GPUs commonly take
TARGET = "TEXELS"
META_KEY = "prt"
OWNER_KEY = "prt_light_map"          # on every image the add-on made: the object it was made for (informative)
UID_KEY = "prt_bake_uid"             # ... and the id of the bake it belongs to (the mesh metadata's ``uid``)
LIGHTING_KEY = "prt_lighting_image"  # on Apply Lighting's images
LIGHTING_SUFFIX = " PRT lighting"
_TMP_PREFIX = "PRT tmp "


class ImageError(BakeError):
    """Light-map images that cannot be read or written, with a message saying what to do."""


@dataclass(frozen=True)
class Atlas:
    """Where the tiles of one light map sit: ``tiles`` tiles of ``resolution``^2 texels in cells of ``resolution
    + 2 * gutter``, ``cols`` x ``rows`` cells per image, tile j in image j // (cols * rows)."""
    resolution: int
    tiles: int
    gutter: int = GUTTER
    cols: int = 1
    rows: int = 1

    @classmethod
    def plan(cls, resolution, tiles, gutter=GUTTER, max_side=MAX_SIDE):
        """The near-square arrangement of ``tiles`` cells (a second image only past ``max_side``)."""
        cell = int(resolution) + 2 * int(gutter)
        fit = max(1, int(max_side) // cell)
        cols = min(int(np.ceil(np.sqrt(tiles))), fit)
        rows = min(-(-int(tiles) // cols), fit)
        return cls(int(resolution), int(tiles), int(gutter), cols, rows)

    @property
    def cell(self):
        return self.resolution + 2 * self.gutter

    @property
    def per_image(self):
        return self.cols * self.rows

    @property
    def image_count(self):
        return -(-self.tiles // self.per_image)

    def image_size(self, i):
        """(width, height) of image ``i``: the last image only as many rows as its tiles fill."""
        n = min(self.per_image, self.tiles - i * self.per_image)
        cols = self.cols if n >= self.cols else n
        return cols * self.cell, -(-n // self.cols) * self.cell

    @property
    def megabytes(self):
        """Memory of the float RGBA images."""
        return sum(w * h for w, h in map(self.image_size, range(self.image_count))) * 16 / 2 ** 20

    def place(self, j):
        """(image index, column, row) of tile j."""
        i, k = divmod(int(j), self.per_image)
        return i, k % self.cols, k // self.cols

    def tile_lookup(self, j):
        """(image index, scale (sx, sy), offset (ox, oy)): tile j's atlas UV is uv' * scale + offset, where uv' is
        the UV clamped to the tile's outer texel centres [0.5 / R, 1 - 0.5 / R]."""
        i, c, r = self.place(j)
        w, h = self.image_size(i)
        R, g = self.resolution, self.gutter
        return i, (R / w, R / h), ((g + c * self.cell) / w, (g + r * self.cell) / h)

    def pack(self, values):
        """The images' RGBA pixels [(h * w, 4)] of per-texel ``values`` (R * R, K), K <= 4 * tiles, gutters filled
        with the tile's edge texels, unused cells zero."""
        R, g = self.resolution, self.gutter
        padded = np.zeros((R * R, 4 * self.tiles), dtype=np.float32)
        padded[:, :values.shape[1]] = values
        out = [np.zeros((h, w, 4), dtype=np.float32) for w, h in map(self.image_size, range(self.image_count))]
        for j in range(self.tiles):
            i, c, r = self.place(j)
            tile = padded[:, 4 * j:4 * j + 4].reshape(R, R, 4)
            y, x = r * self.cell, c * self.cell
            out[i][y:y + self.cell, x:x + self.cell] = np.pad(tile, ((g, g), (g, g), (0, 0)), mode='edge')
        return [o.reshape(-1, 4) for o in out]

    def unpack(self, pixels):
        """(R * R, 4 * tiles) float32 values from the images' pixels [(h * w, 4)] (the inverse of :meth:`pack`)."""
        R, g = self.resolution, self.gutter
        cols = []
        for j in range(self.tiles):
            i, c, r = self.place(j)
            w, h = self.image_size(i)
            px = pixels[i].reshape(h, w, 4)
            y, x = r * self.cell + g, c * self.cell + g
            cols.append(px[y:y + R, x:x + R].reshape(R * R, 4))
        return np.concatenate(cols, axis=1)


def byte_tiles(order, channels, values, gradients_from=None):
    """The tiles of a light map of ``values`` values per texel stored in 8 bits: those whose every value is an SH
    coefficient of band 2 or higher (index 4 or more within its channel's n * n) or a sun gradient's (from index
    ``gradients_from`` on: noisy fits that shade only the glossy fill's directional part); a last tile's zero padding
    counts for nothing. The tiles holding a channel's bands 0 and 1 (most of the energy, and the directional part),
    the split suns' values (sharp shadow edges) or the emitted lighting stay half floats."""
    n2, values = int(order) ** 2, int(values)
    sh = int(channels) * n2
    first = values if gradients_from is None else int(gradients_from)

    def eight_bit(j):
        return all((v < sh and v % n2 >= 4) or v >= first for v in range(4 * j, min(4 * j + 4, values)))
    return tuple(j for j in range(image_count(values)) if eight_bit(j))


def quantise(values, dither=DITHER, seed=0):
    """(codes (N, B, 4) uint8, scale (B, 4) float32, offset (B, 4) float32) of ``values`` (N, B, 4): per tile and
    channel offset = the minimum (exact: code 0) and scale = max - min, code = round((v - offset) / scale * 255),
    with ``dither`` uniform noise in [-0.5, 0.5) steps added before rounding (seeded: the same values give the same
    codes). :func:`dequantise` is the inverse within half a step (a step with dither)."""
    values = np.asarray(values, dtype=np.float32)
    offset = values.min(axis=0)
    scale = (values.max(axis=0) - offset).astype(np.float32)
    x = (values - offset) * np.float32(255) / np.where(scale > 0, scale, np.float32(1))
    if dither:
        x = x + np.random.default_rng(seed).uniform(-0.5, 0.5, x.shape).astype(np.float32)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8), scale, offset


def quantise_signed(D):
    """(codes (N, 4 * tiles) uint8, scale (tiles, 4), offset (tiles, 4)) of signed values D (N, S) (the sun edges'
    corrections, ``bake.transfer.sunedges``), four per tile: per channel
    a = max |D|, code = 127 + round(127 D / a), decoded as code / 255 * scale + offset with scale = 255 a / 127 and
    offset = -a, so that 0 is code 127 exactly; padding channels are 127 (zero)."""
    D = np.asarray(D, dtype=np.float64)
    tiles = -(-D.shape[1] // 4)
    full = np.zeros((len(D), 4 * tiles))
    full[:, :D.shape[1]] = D
    a = np.abs(full).max(axis=0) if len(full) else np.zeros(4 * tiles)
    codes = 127 + np.rint(127 * full / np.where(a > 0, a, 1.0))
    scale, offset = 255.0 * a / 127.0, -a
    return (np.clip(codes, 0, 254).astype(np.uint8), scale.reshape(tiles, 4).astype(np.float32),
            offset.reshape(tiles, 4).astype(np.float32))


def dequantise(codes, scale, offset):
    """(N, B, 4) float32 values code / 255 * scale + offset, as the material's nodes decode the 8-bit tiles."""
    unit = np.asarray(codes, dtype=np.float32) * np.float32(1 / 255)
    return unit * np.asarray(scale, dtype=np.float32) + np.asarray(offset, dtype=np.float32)


@dataclass(frozen=True)
class Split:
    """A light map's tiles in two atlases: ``half`` (half-float OpenEXR) holds every tile not in ``byte_tiles`` in
    order, ``byte`` (8-bit PNG) the tiles ``byte_tiles`` in order; the images are ``half``'s then ``byte``'s. A
    ``texel-atlas-v2`` or ``texel4-v1`` bake has no 8-bit atlas. ``edge``: the sun-edge tiles (``bake.transfer.sunedges``:
    an atlas at ``edge_factor`` times the resolution, four suns per tile) stacked above the 8-bit atlas in its
    image (or in an 8-bit image of their own when there are no 8-bit tiles), so they cost no sampler."""
    half: Atlas
    byte: Atlas = None
    byte_tiles: tuple = ()
    edge: Atlas = None
    edge_factor: int = 0

    @classmethod
    def plan(cls, resolution, tiles, byte=(), edge_suns=0, edge_factor=0):
        """The split of ``tiles`` tiles (those in ``byte`` 8 bits), with sun edges for ``edge_suns`` suns at
        ``edge_factor`` times the resolution when they fit one 8-bit image (else none)."""
        byte = tuple(int(j) for j in byte)
        half = Atlas.plan(resolution, int(tiles) - len(byte))
        split = cls(half, Atlas.plan(resolution, len(byte)) if byte else None, byte)
        if not edge_suns or edge_factor < 2:
            return split
        edge = Atlas.plan(int(resolution) * int(edge_factor), -(-int(edge_suns) // 4))
        with_edge = cls(half, split.byte, byte, edge, int(edge_factor))
        fits = edge.image_count == 1 and (split.byte is None or split.byte.image_count == 1)
        w, h = with_edge.image_size(half.image_count) if fits else (0, 0)
        return with_edge if fits and max(w, h) <= MAX_SIDE else split

    @property
    def _byte_images(self):
        return self.byte.image_count if self.byte else (1 if self.edge else 0)

    def _byte_region(self):
        """(w, h) of the 8-bit atlas in the first 8-bit image (0, 0 without one)."""
        return self.byte.image_size(0) if self.byte else (0, 0)

    def edge_lookup(self, k):
        """(image index, scale, offset) of sun-edge tile k, as :meth:`Atlas.tile_lookup` (the UV clamped to the
        edge tile's outer texel centres), in the image it is stacked in."""
        _i, (sx, sy), (ox, oy) = self.edge.tile_lookup(k)
        i = self.half.image_count
        W, H = self.image_size(i)
        (we, he), (_wb, hb) = self.edge.image_size(0), self._byte_region()
        return i, (sx * we / W, sy * he / H), (ox * we / W, (oy * he + hb) / H)

    @property
    def resolution(self):
        return self.half.resolution

    @property
    def tiles(self):
        return self.half.tiles + (self.byte.tiles if self.byte else 0)

    @property
    def half_tiles(self):
        return tuple(j for j in range(self.tiles) if j not in self.byte_tiles)

    @property
    def image_count(self):
        return self.half.image_count + self._byte_images

    def is_byte(self, i):
        """True for an image of the 8-bit atlas."""
        return i >= self.half.image_count

    def image_size(self, i):
        if not self.is_byte(i):
            return self.half.image_size(i)
        k = i - self.half.image_count
        size = self.byte.image_size(k) if self.byte else (0, 0)
        if self.edge and k == 0:
            (w, h), (we, he) = size, self.edge.image_size(0)
            return max(w, we), h + he
        return size

    @property
    def megabytes(self):
        """Memory of the images: float RGBA (16 bytes a texel), 8-bit RGBA (4)."""
        n = self.half.image_count
        return self.half.megabytes + sum(np.prod(self.image_size(i)) for i in range(n, self.image_count)) * 4 / 2 ** 20

    def tile_lookup(self, j):
        """(image index, scale, offset) of tile j (:meth:`Atlas.tile_lookup` in its own atlas; the first 8-bit
        image's lookups scaled to its size with the edge tiles stacked on it)."""
        if j not in self.byte_tiles:
            return self.half.tile_lookup(self.half_tiles.index(j))
        i, (sx, sy), (ox, oy) = self.byte.tile_lookup(self.byte_tiles.index(j))
        if i or not self.edge:
            return i + self.half.image_count, (sx, sy), (ox, oy)
        (w, h), (W, H) = self.byte.image_size(0), self.image_size(self.half.image_count)
        return self.half.image_count, (sx * w / W, sy * h / H), (ox * w / W, oy * h / H)

    def pack(self, values, dither=DITHER, seed=0, edge_codes=None):
        """(the images' pixels [(h * w, 4)]: float32 for the half-float atlas, uint8 codes for the 8-bit one; the
        8-bit tiles' scale and offset (B, 4)) of per-texel ``values`` (R * R, K), and with an ``edge`` atlas its
        tiles' ``edge_codes`` ((F R)^2, 4 * tiles) uint8 (:func:`quantise_signed`) stacked above the 8-bit tiles."""
        padded = np.zeros((values.shape[0], 4 * self.tiles), dtype=np.float32)
        padded[:, :values.shape[1]] = values
        tiles = padded.reshape(len(padded), self.tiles, 4)
        half = self.half.pack(tiles[:, list(self.half_tiles)].reshape(len(padded), -1))
        scale, offset, byte = np.zeros((0, 4), np.float32), np.zeros((0, 4), np.float32), []
        if self.byte:
            codes, scale, offset = quantise(tiles[:, list(self.byte_tiles)], dither, seed)
            byte = [p.astype(np.uint8) for p in self.byte.pack(codes.reshape(len(padded), -1).astype(np.float32))]
        if self.edge:
            byte[:1] = [self._stacked(byte[0] if byte else None, edge_codes)]
        return half + byte, scale, offset

    def _stacked(self, first, edge_codes):
        """The first 8-bit image's codes (h * w, 4): the 8-bit atlas's first image ``first`` (or none) with the
        edge atlas's tiles above it."""
        W, H = self.image_size(self.half.image_count)
        (w, h), (we, he) = self._byte_region(), self.edge.image_size(0)
        out = np.zeros((H, W, 4), dtype=np.uint8)
        if first is not None:
            out[:h, :w] = first.reshape(h, w, 4)
        edge = self.edge.pack(np.asarray(edge_codes, dtype=np.float32))[0]
        out[h:h + he, :we] = edge.reshape(he, we, 4).astype(np.uint8)
        return out.reshape(-1, 4)

    def unpack_edges(self, pixels, scale, offset):
        """((F R)^2, 4 * tiles) float32 sun-edge corrections from the images' float pixels (the 8-bit ones code /
        255, as Blender reads them) and the edge tiles' ``scale`` and ``offset`` (:func:`quantise_signed`'s inverse)."""
        W, H = self.image_size(self.half.image_count)
        (_w, h), (we, he) = self._byte_region(), self.edge.image_size(0)
        px = pixels[self.half.image_count].reshape(H, W, 4)[h:h + he, :we]
        codes = np.rint(self.edge.unpack([px.reshape(-1, 4)]) * 255)
        unit = codes.astype(np.float32) * np.float32(1 / 255)
        return unit * np.ravel(scale).astype(np.float32) + np.ravel(offset).astype(np.float32)

    def unpack(self, pixels, scale=(), offset=()):
        """(R * R, 4 * tiles) float32 values from the images' float pixels (the 8-bit ones code / 255, as Blender
        reads them) and the 8-bit tiles' ``scale`` and ``offset`` (the inverse of :meth:`pack`)."""
        nh = self.half.image_count
        half = self.half.unpack(pixels[:nh])
        out = np.zeros((len(half), self.tiles, 4), dtype=np.float32)
        out[:, list(self.half_tiles)] = half.reshape(len(half), -1, 4)
        if self.byte:
            byte = list(pixels[nh:])
            if self.edge:                             # the 8-bit atlas's part of the stacked image
                (w, h), (W, H) = self._byte_region(), self.image_size(nh)
                byte[0] = byte[0].reshape(H, W, 4)[:h, :w].reshape(-1, 4)
            codes = np.rint(self.byte.unpack(byte) * 255).reshape(len(half), -1, 4)
            out[:, list(self.byte_tiles)] = dequantise(codes, np.reshape(scale, (-1, 4)), np.reshape(offset, (-1, 4)))
        return out.reshape(len(half), -1)


def atlas_of(meta):
    """The :class:`Split` of a light map's metadata (``texel-atlas-v2``: no 8-bit atlas; ``texel4-v1``: one cell per
    image, no gutter)."""
    R = int(meta["resolution"])
    if meta.get("layout") == LAYOUT:
        byte = tuple(int(j) for j in meta["byte_tiles"])
        g = int(meta["gutter"])
        half = Atlas(R, int(meta["tiles"]) - len(byte), g, int(meta["cols"]), int(meta["rows"]))
        F, edge_tiles = int(meta.get("edge_factor", 0)), int(meta.get("edge_tiles", 0))
        edge = Atlas(R * F, edge_tiles, g, int(meta["edge_cols"]), int(meta["edge_rows"])) if edge_tiles else None
        return Split(half, Atlas(R, len(byte), g, int(meta["byte_cols"]), int(meta["byte_rows"])) if byte else None,
                     byte, edge, F if edge else 0)
    if meta.get("layout") == LAYOUT_V2:
        return Split(Atlas(R, int(meta["tiles"]), int(meta["gutter"]), int(meta["cols"]), int(meta["rows"])))
    return Split(Atlas(R, len(meta["images"]), 0, 1, 1))


def decode_of(meta):
    """(scale, offset) (B, 4) float32 of a light map's 8-bit tiles (none before ``texel-atlas-v3``)."""
    if meta.get("layout") != LAYOUT:
        return np.zeros((0, 4), np.float32), np.zeros((0, 4), np.float32)
    return (np.asarray(meta["byte_scale"], dtype=np.float32).reshape(-1, 4),
            np.asarray(meta["byte_offset"], dtype=np.float32).reshape(-1, 4))


def edge_decode_of(meta):
    """(scale, offset) (tiles, 4) float32 of a light map's sun-edge tiles (none without them)."""
    if not int(meta.get("edge_tiles", 0)):
        return np.zeros((0, 4), np.float32), np.zeros((0, 4), np.float32)
    return (np.asarray(meta["edge_scale"], dtype=np.float32).reshape(-1, 4),
            np.asarray(meta["edge_offset"], dtype=np.float32).reshape(-1, 4))


def image_names(object_name, count, byte_count=0):
    """The atlas images of an object: "<object> PRT atlas" (then " 2", " 3" past ``MAX_SIDE``), then ``byte_count``
    8-bit ones "<object> PRT atlas 8-bit" (" 2", ...)."""
    def names(base, n):
        return [base + (f" {j + 1}" if j else "") for j in range(n)]
    return names(f"{object_name} PRT atlas", count) + names(f"{object_name} PRT atlas{BYTE_SUFFIX}", byte_count)


def lighting_image_name(object_name):
    return f"{object_name}{LIGHTING_SUFFIX}"


def image_count(values_per_texel):
    """RGBA tiles of ``values_per_texel`` values."""
    return -(-int(values_per_texel) // 4)


def read_meta(mesh):
    """The light-map metadata of a mesh as a dict, or None when it has no (valid) light-map bake."""
    meta = schema.read_record(mesh, META_KEY, LAYOUTS, ("order", "channels", "count", "resolution"))
    if meta is None:
        return None
    try:
        meta["images"] = [str(n) for n in meta["images"]]
        atlas = atlas_of(meta)
        scale, offset = decode_of(meta)
        edge_scale, edge_offset = edge_decode_of(meta)
    except (KeyError, TypeError, ValueError):
        return None
    if atlas.image_count != len(meta["images"]) or atlas.tiles < 1 or \
            not len(scale) == len(offset) == len(atlas.byte_tiles) or \
            not len(edge_scale) == len(edge_offset) == (atlas.edge.tiles if atlas.edge else 0):
        return None
    return meta


def is_texel_baked(mesh):
    return read_meta(mesh) is not None


def _pack_file(bpy, img, data, file_format, file_name):
    """Make ``img`` a file image read from the packed file bytes ``data`` (named ``file_name`` should it be
    unpacked), Non-Color, alpha channel-packed, with a fake user."""
    img.pack(data=data, data_len=len(data))          # then a file image read from the packed bytes (this
    img.source = 'FILE'                              # order logs no "source path not found")
    img.file_format = file_format
    img.filepath_raw = "//" + bpy.path.clean_name(file_name) + (".exr" if file_format == 'OPEN_EXR' else ".png")
    img.update()


def _finish_image(img):
    img.colorspace_settings.name = 'Non-Color'
    img.alpha_mode = 'CHANNEL_PACKED'
    img.use_fake_user = True
    return img


def _size(size):
    return (int(size), int(size)) if np.ndim(size) == 0 else tuple(map(int, size))


def new_float_image(bpy, name, size, rgba, half=False, file_name=None, encoded=None):
    """A packed float Non-Color RGBA image of ``rgba`` (w * h, 4) (row 0 = v 0), with a fake user; ``size``:
    (w, h), or one int for a square. ``half``: packed as a half-float ZIP OpenEXR (``bake.store.exr``; values rounded to
    half floats, about a fifth of the bytes; ``encoded``: that file's bytes when already made, :func:`_encoded`),
    named ``file_name`` should it be unpacked; else as Blender packs a float image (32-bit, uncompressed)."""
    w, h = _size(size)
    img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True, is_data=True)
    try:
        rgba = np.ascontiguousarray(rgba, dtype=np.float32)
        if half:
            data = encoded if encoded is not None else exr.encode(rgba.reshape(h, w, 4))
            _pack_file(bpy, img, data, 'OPEN_EXR', file_name or name)
        else:
            img.pixels.foreach_set(rgba.ravel())
            img.pack()
        return _finish_image(img)
    except BaseException:
        bpy.data.images.remove(img)
        raise


def new_byte_image(bpy, name, size, codes, file_name=None, encoded=None):
    """A packed 8-bit Non-Color RGBA image of ``codes`` (w * h, 4) uint8 (row 0 = v 0; Blender reads code / 255),
    packed as a PNG (``bake.store.png``; ``encoded``: its bytes when already made), with a fake user."""
    w, h = _size(size)
    img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=False, is_data=True)
    try:
        data = encoded if encoded is not None else png.encode(np.asarray(codes, dtype=np.uint8).reshape(h, w, 4))
        _pack_file(bpy, img, data, 'PNG', file_name or name)
        return _finish_image(img)
    except BaseException:
        bpy.data.images.remove(img)
        raise


def image_pixels(img):
    """(R * R, 4) float32 pixels of an image (row 0 = v 0)."""
    w, h = img.size
    buf = np.empty(w * h * 4, dtype=np.float32)
    img.pixels.foreach_get(buf)
    return buf.reshape(w * h, 4)


def read_transfer(bpy, mesh):
    """(values (R * R, K) float32, meta) of a texel-baked mesh, K = channels * order**2 (+ suns), the 8-bit tiles
    decoded as the material decodes them. Raises ImageError."""
    meta = read_meta(mesh)
    if meta is None:
        raise ImageError(f"Mesh '{mesh.name}' has no PRT light map: bake it with target Texels first")
    atlas = atlas_of(meta)
    pixels = []
    for i, name in enumerate(meta["images"]):
        img = bpy.data.images.get(name)
        if img is None or tuple(img.size) != atlas.image_size(i) or img.is_float == atlas.is_byte(i):
            raise ImageError(f"Mesh '{mesh.name}': light-map image {name!r} is missing or was changed: bake again")
        pixels.append(image_pixels(img))
    k = meta["channels"] * (meta["order"] ** 2 + int(meta.get("suns", 0)))
    return atlas.unpack(pixels, *decode_of(meta))[:, :k], meta


def _remove_images(bpy, names):
    for name in names:
        img = bpy.data.images.get(name)
        if img is not None:
            bpy.data.images.remove(img)


def _referenced_uids(bpy):
    """The bake ids every mesh's light-map metadata names (a copied mesh names its original's)."""
    out = set()
    for me in bpy.data.meshes:
        meta = read_meta(me) if META_KEY in me else None
        if meta is not None and meta.get("uid"):
            out.add(str(meta["uid"]))
    return out


def collect(bpy):
    """Remove every image the add-on made for a light-map bake (atlas or lighting image) that no mesh's metadata
    names any more: an image belongs to its bake's id (``UID_KEY``), never to an object or mesh name, so renames
    leave it alone and a copied mesh, which names the same id, keeps it alive. Returns the images removed."""
    used = _referenced_uids(bpy)
    gone = [i.name for i in bpy.data.images if i.get(UID_KEY) and str(i[UID_KEY]) not in used]
    _remove_images(bpy, gone)
    return len(gone)


def clear(bpy, mesh):
    """Remove a mesh's light-map metadata, and its images unless a copy of the mesh still names them (images of a
    ``texel4-v1`` bake: those listed and made by the add-on); returns the images removed."""
    meta = read_meta(mesh)
    if meta is None:
        return 0
    del mesh[META_KEY]
    return _remove_legacy(bpy, meta) + collect(bpy)


def _remove_legacy(bpy, meta):
    """Remove the images of a ``texel4-v1`` bake (no id: those it lists that the add-on made); returns how many."""
    if meta is None or meta.get("uid"):
        return 0
    names = [n for n in meta["images"] if bpy.data.images.get(n) is not None and
             bpy.data.images[n].get(OWNER_KEY) is not None]
    _remove_images(bpy, names)
    return len(names)


def _encoded(entry):
    """One object's atlas without Blender (safe in a thread): (its :class:`Split`, (the 8-bit tiles' scale and
    offset, the edge tiles'), [(pixels, their PNG or half-float EXR file bytes) per image])."""
    values = np.asarray(entry["values"], dtype=np.float32)
    meta = entry["meta"]
    F, D = entry.get("edges") or (0, None)
    grads = int(meta.get(schema.SUN_GRADIENTS_KEY, 0))
    first = int(meta["channels"]) * (int(meta["order"]) ** 2 + int(meta.get("suns", 0))) if grads else None
    atlas = Split.plan(entry["resolution"], image_count(values.shape[1]),
                       byte_tiles(meta["order"], meta["channels"], values.shape[1], first),
                       0 if D is None else D.shape[1], F)
    codes, edge_scale, edge_offset = quantise_signed(D) if atlas.edge else (None, np.zeros((0, 4)), np.zeros((0, 4)))
    pixels, scale, offset = atlas.pack(values, edge_codes=codes)
    files = []
    for j, px in enumerate(pixels):
        w, h = _size(atlas.image_size(j))
        files.append(png.encode(np.asarray(px, dtype=np.uint8).reshape(h, w, 4)) if atlas.is_byte(j) else
                     exr.encode(np.ascontiguousarray(px, dtype=np.float32).reshape(h, w, 4)))
    return atlas, (scale, offset, edge_scale, edge_offset), list(zip(pixels, files))


def encode_all(entries):
    """Every entry's :func:`_encoded` atlas into ``entry["encoded"]``, the entries in threads (numpy and zlib
    release the GIL: the PNG and EXR encodes of several objects at once)."""
    if len(entries) < 2:
        for e in entries:
            e["encoded"] = _encoded(e)
        return
    with ThreadPoolExecutor(min(len(entries), _cores())) as pool:
        for e, enc in zip(entries, pool.map(_encoded, entries)):
            e["encoded"] = enc


def _cores():
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _stage(bpy, entry, uid, tmp_names):
    """Make one object's atlas images under temporary names (appended to ``tmp_names`` as made); returns (its
    :class:`Split`, (the 8-bit tiles' scale and offset, the edge tiles')). The pixels and file bytes are
    ``entry["encoded"]`` (:func:`encode_all`), or made here."""
    atlas, decode, images = entry.get("encoded") or _encoded(entry)
    names = image_names(entry["object"], atlas.half.image_count, atlas.image_count - atlas.half.image_count)
    for j, (px, data) in enumerate(images):
        size, tmp = atlas.image_size(j), f"{_TMP_PREFIX}{j} {uid}"
        img = new_byte_image(bpy, tmp, size, px, names[j], encoded=data) if atlas.is_byte(j) else \
            new_float_image(bpy, tmp, size, px, half=True, file_name=names[j], encoded=data)
        img[OWNER_KEY] = entry["object"]
        img[UID_KEY] = uid
        tmp_names.append(img.name)
    return atlas, decode


def _record(meta, atlas, names, uid, decode):
    """A light map's ``mesh["prt"]``: the bake's ``meta`` and where its tiles are (layout ``texel-atlas-v3``);
    ``decode``: the 8-bit tiles' scale and offset, then the edge tiles'."""
    byte, edge = atlas.byte or Atlas(atlas.resolution, 0), atlas.edge or Atlas(0, 0)
    scale, offset, edge_scale, edge_offset = ([float(x) for x in np.ravel(a)] for a in decode)
    return dict(meta, layout=LAYOUT, target=TARGET, resolution=atlas.resolution, images=names, count=atlas.tiles,
                tiles=atlas.tiles, gutter=atlas.half.gutter, cols=atlas.half.cols, rows=atlas.half.rows,
                byte_tiles=list(atlas.byte_tiles), byte_cols=byte.cols, byte_rows=byte.rows,
                byte_scale=scale, byte_offset=offset, dither=int(DITHER), uid=uid, edge_factor=atlas.edge_factor,
                edge_tiles=edge.tiles, edge_cols=edge.cols, edge_rows=edge.rows, edge_scale=edge_scale,
                edge_offset=edge_offset)


def commit(bpy, entries, vertex_store):
    """Write light maps, all or nothing. ``entries``: dicts with object (name), mesh (name), values (R * R, K),
    resolution and meta (the bake's metadata: order, channels...). ``vertex_store``: the vertex store
    (``bake.store.vertex_store``: ``snapshot``, ``restore``, ``clear_transfer``; a light map replaces a vertex bake). Each
    bake gets a new id (``uid`` in the metadata, ``UID_KEY`` on its images); the images are named "<object> PRT
    atlas" and "<object> PRT atlas 8-bit" (Blender adds ".001" where another mesh still uses a bake's image of that
    name) and the metadata records the names they got. Raises ImageError (nothing changed) when an image cannot be
    made or a mesh written. Returns warnings (a failure after every light map is written: the replaced images could
    not be removed; they own nothing any more and the next bake's or Clear's :func:`collect` removes them)."""
    staged = []
    tmp = []
    try:
        encode_all(entries)
        for e in entries:
            start = len(tmp)
            uid = uuid.uuid4().hex
            atlas, decode = _stage(bpy, e, uid, tmp)
            staged.append((e, uid, atlas, tmp[start:], decode))
    except Exception as ex:
        _remove_images(bpy, tmp)
        raise ImageError(f"Could not make the light-map images ({ex}): nothing was changed") from None
    made = [bpy.data.images[n] for n in tmp]
    meshes = [bpy.data.meshes[e["mesh"]] for e, *_rest in staged]
    snaps = [vertex_store.snapshot(mesh) for mesh in meshes]
    replaced = [read_meta(mesh) for mesh in meshes]
    renamed = []
    try:
        for mesh, (e, uid, atlas, names, decode) in zip(meshes, staged):
            vertex_store.clear_transfer(mesh)         # a vertex bake's attributes and metadata (the same key)
            mesh[META_KEY] = _record(e["meta"], atlas, names, uid, decode)
        _name_images(bpy, staged, renamed)
    except Exception as ex:
        for mesh, snap in zip(meshes, snaps):
            vertex_store.restore(mesh, snap)
        for img, name in reversed(renamed):
            img.name = name
        for img in made:
            bpy.data.images.remove(img)
        raise ImageError(f"Could not write the light maps ({ex}): nothing was changed") from None
    try:                                              # every new light map is complete: removals come last
        for old in replaced:
            _remove_legacy(bpy, old)
        collect(bpy)                                  # the replaced bakes' images no mesh names any more
    except Exception as ex:
        return [f"The light maps are written, but removing what they replace failed ({ex}): the old images own "
                "nothing any more; the next bake or Clear removes them"]
    return []


def _name_images(bpy, staged, renamed):
    """Give the staged images their final names and record them in the metadata; a replaced bake's image that no
    mesh names any more steps aside first (so the new one takes its name, not a ".001" one). Every rename is
    appended to ``renamed`` as (image, its name before) as it is made."""
    used = _referenced_uids(bpy)
    for e, _uid, atlas, names, _decode in staged:
        imgs = [bpy.data.images[n] for n in names]
        wanted = image_names(e["object"], atlas.half.image_count, atlas.image_count - atlas.half.image_count)
        for img, want in zip(imgs, wanted):
            held = bpy.data.images.get(want)
            if held is not None and held != img and held.get(UID_KEY) and str(held[UID_KEY]) not in used:
                renamed.append((held, held.name))
                held.name = f"PRT old {str(held[UID_KEY])[:8]} {want}"
            renamed.append((img, img.name))
            img.name = want
        mesh = bpy.data.meshes[e["mesh"]]
        mesh[META_KEY]["images"] = [img.name for img in imgs]
        mesh.update()


def write_lighting(bpy, object_name, meta, rgb):
    """Write (R * R, 3) lighting into the float image "<object name> PRT lighting" (alpha 1) of the light map whose
    metadata is ``meta``, replacing the one written for the same bake (found by its id, whatever its name). Packed as
    a half-float EXR (11 bits: 0.05%, under the bake's error; the demo's eight took 1.1 MB as 32-bit) unless a value
    is past the half floats' 65504 (then 32-bit)."""
    R = int(meta["resolution"])
    rgba = np.ones((R * R, 4), dtype=np.float32)
    rgba[:, :3] = rgb
    uid = str(meta.get("uid", ""))
    name = lighting_image_name(object_name)
    old = [i for i in bpy.data.images if i.get(LIGHTING_KEY) and (
        (uid and str(i.get(UID_KEY, "")) == uid) or (not uid and i.name == name))]
    half = bool(np.all(np.abs(rgba) < 65504))
    img = new_float_image(bpy, _TMP_PREFIX + name, R, rgba, half=half, file_name=name)
    img[OWNER_KEY] = object_name
    img[LIGHTING_KEY] = 1
    if uid:
        img[UID_KEY] = uid
    for o in old:
        bpy.data.images.remove(o)
    img.name = name
    return img
