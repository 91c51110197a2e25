# SPDX-License-Identifier: GPL-3.0-or-later
"""Light-map storage: per-texel transfer in float images packed into the .blend file.

Layout ``texel4-v1``
--------------------
Per texel the same flat vector of K values as the vertex store (``bake.transfer``, layout ``flat4-v1``: K = n*n
scalar or 3*n*n RGB channel-major, then ``channels`` values per split sun), four values per RGBA image:
image j ("<object name> PRT t<j>") holds values 4j..4j+3 as R, G, B, A (the last one zero-padded).
Images are square (``resolution``), 32-bit float, Non-Color (no color management, signed values kept), alpha
``CHANNEL_PACKED`` (alpha is data, never premultiplied), packed into the .blend (as OpenEXR, bit-exact: a saved,
reopened or moved file keeps them; nothing is written outside the .blend) with a fake user. Pixel row 0 is v = 0.

``mesh["prt"]`` holds the metadata like a vertex bake, with layout ``texel4-v1``, target ``TEXELS``, resolution,
uv_map, images (names, in order), texels (covered texels), invalid_filled (texels filled from neighbours), count.

Writing is all or nothing (:func:`commit`): every new image is made under a temporary name first; only when all exist
are the old images removed and the new ones renamed, then the metadata written. A failure removes the new images and
leaves every old image and mesh as it was.
"""

import numpy as np

from . import schema
from .errors import BakeError

LAYOUT = "texel4-v1"
TARGET = "TEXELS"
META_KEY = "prt"
OWNER_KEY = "prt_light_map"          # on every image the add-on made: the object it belongs to
LIGHTING_SUFFIX = " PRT lighting"
_TMP_PREFIX = "PRT tmp "


class ImageError(BakeError):
    """Light-map images that cannot be read or written, with a message saying what to do."""


def image_names(object_name, count):
    return [f"{object_name} PRT t{j}" for j in range(count)]


def lighting_image_name(object_name):
    return f"{object_name}{LIGHTING_SUFFIX}"


def image_count(values_per_texel):
    return -(-int(values_per_texel) // 4)


def read_meta(mesh):
    """The light-map metadata of a mesh as a dict, or None when it has no (valid) light-map bake."""
    meta = schema.read_record(mesh, META_KEY, LAYOUT, ("order", "channels", "count", "resolution"))
    if meta is None:
        return None
    try:
        meta["images"] = [str(n) for n in meta["images"]]
    except (KeyError, TypeError):
        return None
    return meta


def is_texel_baked(mesh):
    return read_meta(mesh) is not None


def new_float_image(bpy, name, resolution, rgba):
    """A packed 32-bit float Non-Color RGBA image of ``rgba`` (R * R, 4) (row 0 = v 0), with a fake user."""
    R = int(resolution)
    img = bpy.data.images.new(name, R, R, alpha=True, float_buffer=True, is_data=True)
    try:
        img.colorspace_settings.name = 'Non-Color'
        img.alpha_mode = 'CHANNEL_PACKED'
        img.pixels.foreach_set(np.ascontiguousarray(rgba, dtype=np.float32).ravel())
        img.use_fake_user = True
        img.pack()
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
    R = meta["resolution"]
    cols = []
    for name in meta["images"]:
        img = bpy.data.images.get(name)
        if img is None or tuple(img.size) != (R, R) or not img.is_float:
            raise ImageError(f"Mesh '{mesh.name}': light-map image {name!r} is missing or was changed: bake again")
        cols.append(image_pixels(img))
    k = meta["channels"] * (meta["order"] ** 2 + int(meta.get("suns", 0)))
    return np.concatenate(cols, axis=1)[:, :k], meta


def _remove_images(bpy, names):
    for name in names:
        img = bpy.data.images.get(name)
        if img is not None:
            bpy.data.images.remove(img)


def clear(bpy, mesh):
    """Remove a mesh's light-map images (those the add-on made) and its light-map metadata; returns images removed."""
    meta = read_meta(mesh)
    if meta is None:
        return 0
    names = [n for n in meta["images"] if bpy.data.images.get(n) is not None and
             bpy.data.images[n].get(OWNER_KEY) is not None]
    _remove_images(bpy, names)
    del mesh[META_KEY]
    return len(names)


def remove_owned(bpy, object_name):
    """Remove the light-map transfer images the add-on made for an object (after a vertex bake replaced them)."""
    names = [i.name for i in bpy.data.images if i.get(OWNER_KEY) == object_name and
             not i.name.endswith(LIGHTING_SUFFIX)]
    _remove_images(bpy, names)
    return len(names)


def _stage(bpy, entry, tmp_names):
    """Make one object's images under temporary names (appended to ``tmp_names`` as made)."""
    values = np.asarray(entry["values"], dtype=np.float32)
    R = int(entry["resolution"])
    count = image_count(values.shape[1])
    padded = np.zeros((R * R, 4 * count), dtype=np.float32)
    padded[:, :values.shape[1]] = values
    for j in range(count):
        img = new_float_image(bpy, f"{_TMP_PREFIX}{entry['object']} {j}", R, padded[:, 4 * j:4 * j + 4])
        img[OWNER_KEY] = entry["object"]
        tmp_names.append(img.name)
    return count


def commit(bpy, entries, clear_vertex_store):
    """Write light maps, all or nothing. ``entries``: dicts with object (name), mesh (name), values (R * R, K),
    resolution and meta (the bake's metadata). ``clear_vertex_store(mesh)`` removes a vertex bake's data.
    Raises ImageError (nothing changed) when an image cannot be made."""
    staged = []
    tmp = []
    try:
        for e in entries:
            start = len(tmp)
            count = _stage(bpy, e, tmp)
            staged.append((e, tmp[start:start + count]))
    except Exception as ex:
        _remove_images(bpy, tmp)
        raise ImageError(f"Could not make the light-map images ({ex}): nothing was changed") from None
    for e, names in staged:
        mesh = bpy.data.meshes[e["mesh"]]
        clear(bpy, mesh)
        clear_vertex_store(mesh)
        final = image_names(e["object"], len(names))
        _remove_images(bpy, final)                # a stale image of the same name (e.g. from an older file)
        for name, want in zip(names, final):
            bpy.data.images[name].name = want
        mesh[META_KEY] = dict(e["meta"], layout=LAYOUT, target=TARGET, resolution=int(e["resolution"]),
                              images=final, count=len(final))
        mesh.update()


def write_lighting(bpy, object_name, resolution, rgb):
    """Write (R * R, 3) lighting into the float image "<object name> PRT lighting" (alpha 1), replacing it."""
    R = int(resolution)
    rgba = np.ones((R * R, 4), dtype=np.float32)
    rgba[:, :3] = rgb
    name = lighting_image_name(object_name)
    old = bpy.data.images.get(name)
    img = new_float_image(bpy, _TMP_PREFIX + name, R, rgba)
    img[OWNER_KEY] = object_name
    if old is not None:
        bpy.data.images.remove(old)
    img.name = name
    return img
