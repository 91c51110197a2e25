# SPDX-License-Identifier: GPL-3.0-or-later
"""Light-map storage: per-texel transfer in one float atlas image per object, packed into the .blend file.

Layout ``texel-atlas-v2``
-------------------------
Per texel the same flat vector of K values as the vertex store (``bake.storage``, layout ``flat4-v1``: K = n*n
scalar or 3*n*n RGB channel-major, then ``channels`` values per split sun), four values per RGBA *tile*: tile j holds
values 4j..4j+3 as R, G, B, A (the last one zero-padded). Every tile is a resolution x resolution map over the UV
map; the tiles of an object sit side by side in one image ("<object name> PRT atlas"; a second one only when a side
would pass ``MAX_SIDE``), ``cols`` x ``rows`` cells of ``resolution + 2 * gutter`` texels, tile j in cell
(j % cols, j // cols) counted from the bottom left. The gutter repeats the tile's edge texels (:class:`Atlas`), so
Linear filtering, mipmaps and anisotropic lookups a few texels wide never mix two tiles: Eevee samples every Image
Texture node that reads one image through one texture sampler, so an object's light map costs one of the GPU's
samplers however many coefficients it holds (it cost one per four values before: 51 at order 8 RGB with 4 suns).
Images are float, Non-Color (no color management, signed values kept), alpha ``CHANNEL_PACKED`` (alpha is data,
never premultiplied), packed into the .blend as half-float ZIP OpenEXR (``bake.exr``; the values are half floats,
relative precision 2^-11, under a bake's error by two orders: the README measures it; nothing is written outside the
.blend) with a fake user. Pixel row 0 is v = 0.

``mesh["prt"]`` holds the metadata like a vertex bake, with layout ``texel-atlas-v2``, target ``TEXELS``, resolution,
uv_map, images (names, in order), tiles, gutter, cols, rows, texels (covered texels), invalid_filled (texels filled
from neighbours), count (= tiles). Bakes of the earlier layout ``texel4-v1`` (one image per tile, no gutter) are
still read and shaded: they are an atlas of one cell per image.

Writing is all or nothing (:func:`commit`): every new image is made under a temporary name first; only when all exist
are the old images removed and the new ones renamed, then the metadata written. A failure removes the new images and
leaves every old image and mesh as it was.
"""

import uuid
from dataclasses import dataclass

import numpy as np

from . import exr, schema
from .errors import BakeError

LAYOUT = "texel-atlas-v2"
LAYOUTS = (LAYOUT, "texel4-v1")      # read: the atlas, and one image per tile (files from before the atlas)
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


def atlas_of(meta):
    """The :class:`Atlas` of a light map's metadata (a ``texel4-v1`` bake: one cell per image, no gutter)."""
    if meta.get("layout") == LAYOUT:
        return Atlas(int(meta["resolution"]), int(meta["tiles"]), int(meta["gutter"]), int(meta["cols"]),
                     int(meta["rows"]))
    return Atlas(int(meta["resolution"]), len(meta["images"]), 0, 1, 1)


def image_names(object_name, count):
    """The atlas images of an object: "<object> PRT atlas" (then " 2", " 3" past ``MAX_SIDE``)."""
    return [f"{object_name} PRT atlas" + (f" {j + 1}" if j else "") for j in range(count)]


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
    except (KeyError, TypeError, ValueError):
        return None
    if atlas.image_count != len(meta["images"]) or atlas.tiles < 1:
        return None
    return meta


def is_texel_baked(mesh):
    return read_meta(mesh) is not None


def new_float_image(bpy, name, size, rgba, half=False, file_name=None):
    """A packed float Non-Color RGBA image of ``rgba`` (w * h, 4) (row 0 = v 0), with a fake user; ``size``:
    (w, h), or one int for a square. ``half``: packed as a half-float ZIP OpenEXR (``bake.exr``; values rounded to
    half floats, about a fifth of the bytes), named ``file_name`` should it be unpacked; else as Blender packs a
    float image (32-bit, uncompressed)."""
    w, h = (int(size), int(size)) if np.ndim(size) == 0 else map(int, size)
    img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True, is_data=True)
    try:
        rgba = np.ascontiguousarray(rgba, dtype=np.float32)
        if half:
            data = exr.encode(rgba.reshape(h, w, 4))
            img.pack(data=data, data_len=len(data))      # then a file image read from the packed bytes (this
            img.source = 'FILE'                          # order logs no "source path not found")
            img.file_format = 'OPEN_EXR'
            img.filepath_raw = "//" + bpy.path.clean_name(file_name or name) + ".exr"
            img.update()
        else:
            img.pixels.foreach_set(rgba.ravel())
            img.pack()
        img.colorspace_settings.name = 'Non-Color'
        img.alpha_mode = 'CHANNEL_PACKED'
        img.use_fake_user = True
    except BaseException:
        bpy.data.images.remove(img)
        raise
    return img


def image_pixels(img):
    """(R * R, 4) float32 pixels of an image (row 0 = v 0)."""
    w, h = img.size
    buf = np.empty(w * h * 4, dtype=np.float32)
    img.pixels.foreach_get(buf)
    return buf.reshape(w * h, 4)


def read_transfer(bpy, mesh):
    """(values (R * R, K) float32, meta) of a texel-baked mesh, K = channels * order**2 (+ suns). Raises ImageError."""
    meta = read_meta(mesh)
    if meta is None:
        raise ImageError(f"Mesh '{mesh.name}' has no PRT light map: bake it with target Texels first")
    atlas = atlas_of(meta)
    pixels = []
    for i, name in enumerate(meta["images"]):
        img = bpy.data.images.get(name)
        if img is None or tuple(img.size) != atlas.image_size(i) or not img.is_float:
            raise ImageError(f"Mesh '{mesh.name}': light-map image {name!r} is missing or was changed: bake again")
        pixels.append(image_pixels(img))
    k = meta["channels"] * (meta["order"] ** 2 + int(meta.get("suns", 0)))
    return atlas.unpack(pixels)[:, :k], meta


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


def _stage(bpy, entry, uid, tmp_names):
    """Make one object's atlas images under temporary names (appended to ``tmp_names`` as made); returns its
    :class:`Atlas`."""
    values = np.asarray(entry["values"], dtype=np.float32)
    atlas = Atlas.plan(entry["resolution"], image_count(values.shape[1]))
    names = image_names(entry["object"], atlas.image_count)
    for j, px in enumerate(atlas.pack(values)):
        w, h = atlas.image_size(j)
        img = new_float_image(bpy, f"{_TMP_PREFIX}{j} {uid}", (w, h), px, half=True, file_name=names[j])
        img[OWNER_KEY] = entry["object"]
        img[UID_KEY] = uid
        tmp_names.append(img.name)
    return atlas


def commit(bpy, entries, clear_vertex_store):
    """Write light maps, all or nothing. ``entries``: dicts with object (name), mesh (name), values (R * R, K),
    resolution and meta (the bake's metadata). ``clear_vertex_store(mesh)`` removes a vertex bake's data.
    Each bake gets a new id (``uid`` in the metadata, ``UID_KEY`` on its images); the images are named
    "<object> PRT atlas" (Blender adds ".001" where another bake's image holds the name) and the metadata records
    the names they got. Raises ImageError (nothing changed) when an image cannot be made."""
    staged = []
    tmp = []
    try:
        for e in entries:
            start = len(tmp)
            uid = uuid.uuid4().hex
            atlas = _stage(bpy, e, uid, tmp)
            staged.append((e, uid, atlas, tmp[start:]))
    except Exception as ex:
        _remove_images(bpy, tmp)
        raise ImageError(f"Could not make the light-map images ({ex}): nothing was changed") from None
    for e, uid, atlas, names in staged:
        mesh = bpy.data.meshes[e["mesh"]]
        _remove_legacy(bpy, read_meta(mesh))
        clear_vertex_store(mesh)
        mesh[META_KEY] = dict(e["meta"], layout=LAYOUT, target=TARGET, resolution=atlas.resolution,
                              images=names, count=atlas.tiles, tiles=atlas.tiles, gutter=atlas.gutter,
                              cols=atlas.cols, rows=atlas.rows, uid=uid)
    collect(bpy)                                      # the replaced bakes' images no mesh names any more
    for e, _uid, _atlas, names in staged:
        final = []
        for name, want in zip(names, image_names(e["object"], len(names))):
            img = bpy.data.images[name]
            img.name = want
            final.append(img.name)
        mesh = bpy.data.meshes[e["mesh"]]
        mesh[META_KEY]["images"] = final
        mesh.update()


def write_lighting(bpy, object_name, meta, rgb):
    """Write (R * R, 3) lighting into the float image "<object name> PRT lighting" (alpha 1) of the light map whose
    metadata is ``meta``, replacing the one written for the same bake (found by its id, whatever its name)."""
    R = int(meta["resolution"])
    rgba = np.ones((R * R, 4), dtype=np.float32)
    rgba[:, :3] = rgb
    uid = str(meta.get("uid", ""))
    name = lighting_image_name(object_name)
    old = [i for i in bpy.data.images if i.get(LIGHTING_KEY) and (
        (uid and str(i.get(UID_KEY, "")) == uid) or (not uid and i.name == name))]
    img = new_float_image(bpy, _TMP_PREFIX + name, R, rgba)
    img[OWNER_KEY] = object_name
    img[LIGHTING_KEY] = 1
    if uid:
        img[UID_KEY] = uid
    for o in old:
        bpy.data.images.remove(o)
    img.name = name
    return img
