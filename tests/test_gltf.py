"""glTF export (#36, docs/gltf.md): a bake exported with Blender's own exporter (File > Export > glTF 2.0) as the
``PRTBAKE_transfer`` extension, read back by a .glb reader of this file (json and numpy: independent of the exporter),
and re-imported with Blender's importer.

- vertex bakes (Shadowed scalar, Interreflected RGB, a split sun and a Point lamp): every exported vertex carries its
  Blender vertex's transfer within the stated 16-bit error; the lighting, suns, strength and environment rotation
  are the scene's; the shading computed here from the file with the documented formula equals Apply Lighting's;
- light maps (Interreflected RGB with a split sun: 16-bit and 8-bit tiles, sun edges): every tile decodes to the
  store's values, the documented lookup and formula give Apply Lighting's texels;
- daytime keys, EXT_lights_image_based's irradiance (glTF frame, no Condon-Shortley phase), the user's original
  materials in the file (the .blend keeps its PRT materials), an object without a bake exported unchanged, a stale
  bake and one the format cannot hold reported (the rest exported).
"""

import json
import math
import os
import struct
import unittest
import zlib

import numpy as np

import harness
import test_bake_support as sup
from test_lightmap import cycles_emit_bake, plane_with_uv

NAME = "PRTBAKE_transfer"
SUN = np.array([0.3, 0.2, 0.9]) / np.linalg.norm([0.3, 0.2, 0.9])
SUN_FLUX = np.array([2.0, 1.8, 1.5])
COEFFS = np.zeros((9, 3))
COEFFS[0], COEFFS[2], COEFFS[3], COEFFS[4], COEFFS[8] = [0.6, 0.7, 0.9], [0.2, 0.2, 0.3], [0.05, -0.04, 0.02], \
    [0.05, 0.05, 0.02], [-0.03, 0.02, 0.04]
STRENGTH, ANGLE = 1.3, 0.4


# ----------------------------------------------------------------------------------------------------------------
# An independent .glb reader

def read_glb(path):
    """(json dict, binary chunk bytes) of a .glb file."""
    data = open(path, "rb").read()
    magic, version, _length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2
    n, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON"
    js = json.loads(data[20:20 + n])
    binary = b""
    if 20 + n < len(data):
        m, kind = struct.unpack_from("<I4s", data, 20 + n)
        assert kind == b"BIN\x00"
        binary = data[28 + n:28 + n + m]
    return js, binary


_TYPES = {5126: np.float32, 5123: np.uint16, 5121: np.uint8, 5125: np.uint32, 5122: np.int16}
_COMPS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def accessor(js, binary, i):
    """(values (count, comps) in the accessor's own type, the accessor dict)."""
    a = js["accessors"][i]
    bv = js["bufferViews"][a["bufferView"]]
    comps = _COMPS[a["type"]]
    dt = np.dtype(_TYPES[a["componentType"]])
    off = bv.get("byteOffset", 0) + a.get("byteOffset", 0)
    stride = bv.get("byteStride", comps * dt.itemsize)
    assert stride == comps * dt.itemsize
    return np.frombuffer(binary, dt, a["count"] * comps, off).reshape(a["count"], comps), a


def image_bytes(js, binary, texture):
    img = js["images"][js["textures"][texture]["source"]]
    bv = js["bufferViews"][img["bufferView"]]
    assert img["mimeType"] == "image/png"
    return binary[bv.get("byteOffset", 0):bv.get("byteOffset", 0) + bv["byteLength"]]


def decode_png(data):
    """(h, w, 4) uint8 of an 8-bit RGBA PNG, rows as the file stores them (the top first)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat = 8, b""
    while pos < len(data):
        n, kind = struct.unpack_from(">I4s", data, pos)
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype = struct.unpack_from(">IIBB", body)
            assert (depth, ctype) == (8, 6)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 4 * w)
    out = np.zeros((h, 4 * w), np.int32)
    prev = np.zeros(4 * w, np.int32)
    for y in range(h):
        f, row = raw[y, 0], raw[y, 1:].astype(np.int32)
        cur = np.zeros(4 * w, np.int32)
        if f in (0, 2):
            cur = (row + (prev if f == 2 else 0)) % 256
        else:
            for x in range(4 * w):
                a = cur[x - 4] if x >= 4 else 0
                b, c = prev[x], (prev[x - 4] if x >= 4 else 0)
                if f == 1:
                    p = a
                elif f == 3:
                    p = (a + b) // 2
                else:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[x] = (row[x] + p) % 256
        out[y] = cur
        prev = cur
    return out.reshape(h, w, 4).astype(np.uint8)


def bottom_up(texture_pixels):
    """The doc's pixel rows: py = 0 at the bottom (the PNG's last row)."""
    return texture_pixels[::-1]


# ----------------------------------------------------------------------------------------------------------------
# The documented formulas, written here again (not the add-on's code)

def rotate_z(coeffs, a):
    """The doc's rotation about Blender +Z of (n*n, 3) coefficients."""
    c = np.array(coeffs, dtype=np.float64)
    out = c.copy()
    n = int(round(math.sqrt(len(c))))
    for l in range(n):
        for m in range(1, l + 1):
            p, q = l * (l + 1) + m, l * (l + 1) - m
            out[p] = math.cos(m * a) * c[p] - math.sin(m * a) * c[q]
            out[q] = math.sin(m * a) * c[p] + math.cos(m * a) * c[q]
    return out


def doc_shading(t, ext, root, edges=None):
    """docs/gltf.md "The shading formula": per point RGB lighting of flat vectors t (N, >= K)."""
    n, C = ext["order"], ext["channels"]
    L = np.reshape(root["lighting"], (-1, 3))
    k = min(n, int(round(math.sqrt(len(L))))) ** 2
    out = np.zeros((len(t), 3))
    for c in range(3):
        base = c * n * n if C == 3 else 0
        out[:, c] = t[:, base:base + k] @ L[:k, c]
        for s, col in enumerate(ext["columns"]):
            F = root["suns"][col["sun"]]["flux"] if "sun" in col else col["flux"]
            T = t[:, C * n * n + C * s + (c if C == 3 else 0)]
            if edges is not None:
                T = T + edges[:, s]
            out[:, c] += T * F[c]
    out = np.maximum(out, 0)
    if ext["emission"]:
        e = C * (n * n + len(ext["columns"]))
        out += t[:, e:e + 3]
    return out


def doc_lookup(pixels, x, y, R, uv):
    """docs/gltf.md "The lookup": decoded pixels (H, W, 4), rows from the bottom; uv (N, 2) Blender convention."""
    u = np.clip(uv, 0.5 / R, 1 - 0.5 / R)
    t = u * R - 0.5
    i0 = np.floor(t).astype(int)
    f = t - i0

    def P(di, dj):
        return pixels[y + i0[:, 1] + dj, x + i0[:, 0] + di]
    fx, fy = f[:, :1], f[:, 1:]
    return (P(0, 0) * (1 - fx) + P(1, 0) * fx) * (1 - fy) + (P(0, 1) * (1 - fx) + P(1, 1) * fx) * fy


def decode_tile(js, binary, tile, cache):
    """The decoded pixels (H, W, 4) float64 of a tile's texture(s), rows from the bottom."""
    def px(i):
        if i not in cache:
            cache[i] = bottom_up(decode_png(image_bytes(js, binary, i))).astype(np.float64)
        return cache[i]
    if tile["encoding"] == "U16":
        code = 256 * px(tile["texture"]) + px(tile["textureLow"])
        return code / 65535 * np.array(tile["scale"]) + np.array(tile["offset"])
    assert tile["encoding"] == "U8"
    return px(tile["texture"]) / 255 * np.array(tile["scale"]) + np.array(tile["offset"])


def tile_values(js, binary, tiles, R, cache):
    """(R * R, 4 * tiles) the tiles' texels (texel (i, j) at row j * R + i), decoded."""
    cols = []
    for tile in tiles:
        p = decode_tile(js, binary, tile, cache)
        cols.append(p[tile["y"]:tile["y"] + R, tile["x"]:tile["x"] + R].reshape(R * R, 4))
    return np.concatenate(cols, axis=1)


def ibl_basis_no_phase(d):
    """The 9 real SH without the Condon-Shortley phase (Ramamoorthi and Hanrahan's) at unit directions (N, 3)."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.stack([0.282095 + 0 * x, 0.488603 * y, 0.488603 * z, 0.488603 * x, 1.092548 * x * y,
                     1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z, 0.546274 * (x * x - y * y)], 1)


def cs_basis(d):
    """The add-on's 9 real SH (with the Condon-Shortley phase) at Blender directions (N, 3)."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.stack([0.282095 + 0 * x, -0.488603 * y, 0.488603 * z, -0.488603 * x, 1.092548 * x * y,
                     -1.092548 * y * z, 0.315392 * (3 * z * z - 1), -1.092548 * x * z, 0.546274 * (x * x - y * y)], 1)


# ----------------------------------------------------------------------------------------------------------------

class GltfCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import addon_utils
        addon_utils.enable("io_scene_gltf2", default_set=True)
        cls.bpy = sup.bpy()
        cls.ops_gltf = harness.addon_module("operators.gltf")
        cls.fmt = harness.addon_module("bake.export.format")
        cls.vertex_store = harness.addon_module("bake.store.vertex_store")
        cls.images = harness.addon_module("bake.store.images")
        cls.lighting = harness.addon_module("bake.lighting.lighting")
        cls.daytime = harness.addon_module("bake.lighting.daytime")

    def lit_scene(self):
        scene = harness.reset()
        self.lighting.store(scene, COEFFS, "test", "h1", suns=[(SUN, SUN_FLUX, (0.01, 0.0))])
        scene.prt.strength = STRENGTH
        scene.prt.env_rotation = (0.0, 0.0, ANGLE)
        lamp = self.bpy.data.lights.new("Lamp", 'POINT')
        lamp.energy = 40.0
        ob = self.bpy.data.objects.new("Lamp", lamp)
        ob.location = (1.0, -1.0, 1.5)
        scene.collection.objects.link(ob)
        self.bpy.context.view_layer.update()
        return scene

    def export(self, name, **kw):
        path = harness.tmp_path(name)
        result = self.bpy.ops.export_scene.gltf(filepath=path, export_format='GLB', **kw)
        self.assertEqual(result, {'FINISHED'})
        js, binary = read_glb(path)
        return js, binary, list(self.ops_gltf.last_report), path

    def primitives_of(self, js, object_name):
        node = next(n for n in js["nodes"] if n.get("name") == object_name)
        return js["meshes"][node["mesh"]]["primitives"]

    def check_root(self, root, scene):
        """The root extension against the scene's lighting, by the doc's rules."""
        self.assertEqual(root["version"], 2)
        self.assertEqual(root["order"], 3)
        np.testing.assert_allclose(np.reshape(root["raw"], (-1, 3)), COEFFS, atol=1e-12)
        self.assertAlmostEqual(root["strength"], STRENGTH)
        self.assertAlmostEqual(root["envRotation"]["euler"][2], ANGLE, places=6)
        np.testing.assert_allclose(np.reshape(root["lighting"], (-1, 3)), STRENGTH * rotate_z(COEFFS, ANGLE),
                                   atol=1e-6)
        np.testing.assert_allclose(np.reshape(root["lighting"], (-1, 3)),
                                   self.daytime.current_lighting(scene), atol=1e-9)
        R = np.reshape(root["envRotation"]["matrix"], (3, 3))
        (sun,) = root["suns"]
        np.testing.assert_allclose(sun["direction"], R @ SUN, atol=1e-9)
        self.assertAlmostEqual(sun["direction"][2], SUN[2], places=6)     # a rotation about Z
        np.testing.assert_allclose(sun["flux"], STRENGTH * SUN_FLUX, atol=1e-9)
        self.assertAlmostEqual(sun["discRadius"], 0.01)


# ----------------------------------------------------------------------------------------------------------------

class VertexExportTest(GltfCase):
    def build(self, mode):
        scene = self.lit_scene()
        ground = sup.grid("Ground", size=4.0, cuts=10, mat=sup.diffuse_material("ground", (0.7, 0.6, 0.5)))
        ball = sup.uv_sphere("Ball", radius=0.6, location=(0, 0, 0.9), mat=sup.diffuse_material("ball", (0.3, 0.5, 0.8)))
        plain = sup.grid("Plain", size=0.5, cuts=2, location=(3.0, 3.0, 0.2), mat=sup.diffuse_material("plain"))
        sup.select_only([ground, ball])
        r = self.bpy.ops.prt.bake_transfer(order=3, samples=64, mode=mode, bounces=1, target='VERTICES')
        self.assertEqual(r, {'FINISHED'})
        self.assertEqual(self.bpy.ops.prt.setup_shading(), {'FINISHED'})
        sup.select_only([ground, ball])
        self.assertEqual(self.bpy.ops.prt.apply_lighting(), {'FINISHED'})
        return scene, (ground, ball), plain

    def vertex_map(self, js, binary, prim, ob):
        """Blender vertex index of each exported vertex (positions: glTF (x, y, z) is Blender (x, -z, y))."""
        pos, _a = accessor(js, binary, prim["attributes"]["POSITION"])
        p = pos.astype(np.float64)[:, [0, 2, 1]] * [1, -1, 1]
        co = np.array([v.co[:] for v in ob.data.vertices])
        d = ((p[:, None, :] - co[None, :, :]) ** 2).sum(-1)
        idx = d.argmin(axis=1)
        self.assertLess(float(np.sqrt(d.min(axis=1)).max()), 1e-5)
        return idx

    def stored_flat(self, ob):
        meta = self.vertex_store.read_meta(ob.data)
        buf = np.empty((len(ob.data.vertices), 4 * int(meta["count"])), np.float32)
        tmp = np.empty(len(ob.data.vertices) * 4, np.float32)
        for j in range(int(meta["count"])):
            ob.data.attributes[f"prt_t{j}"].data.foreach_get("color", tmp)
            buf[:, 4 * j:4 * j + 4] = tmp.reshape(-1, 4)
        return buf.astype(np.float64), meta

    def decoded(self, js, binary, prim, ext):
        codes = [accessor(js, binary, prim["attributes"][n]) for n in ext["attributes"]]
        for values, a in codes:
            self.assertEqual((a["componentType"], a["type"], a.get("normalized")), (5123, "VEC4", True))
        t = np.concatenate([v.astype(np.float64) / 65535 for v, _a in codes], axis=1)
        return t * np.array(ext["decode"]["scale"]) + np.array(ext["decode"]["offset"])

    def run_mode(self, mode, channels):
        scene, baked, plain = self.build(mode)
        js, binary, report, path = self.export(f"vertex_{mode}.glb")
        self.assertIn(NAME, js["extensionsUsed"])
        self.assertNotIn(NAME, js.get("extensionsRequired", []))
        root = js["extensions"][NAME]
        self.check_root(root, scene)
        worst = {}
        for ob in baked:
            (prim,) = self.primitives_of(js, ob.name)
            ext = prim["extensions"][NAME]
            self.assertEqual((ext["target"], ext["order"], ext["channels"], ext["mode"]), ("VERTICES", 3, channels, mode))
            self.assertEqual(ext["columns"][0], {"sun": 0})
            np.testing.assert_allclose(ext["columns"][1]["flux"], [40.0, 40.0, 40.0])       # the Point lamp
            self.assertEqual(ext["values"], channels * (9 + 2))
            self.assertEqual(ext["stale"], "")
            # No float copies of the transfer (the exporter's "all vertex colors"): only the file's own accessors.
            extra = set(prim["attributes"]) - {"POSITION", "NORMAL", "TEXCOORD_0", "COLOR_0"} - set(ext["attributes"])
            self.assertEqual(extra, set())
            vid = self.vertex_map(js, binary, prim, ob)
            stored, meta = self.stored_flat(ob)
            t = self.decoded(js, binary, prim, ext)
            bound = np.array(ext["decode"]["scale"]) / 131070 + 1e-6 * np.abs(stored[vid]) + 1e-9
            err = np.abs(t - stored[vid])
            self.assertTrue(np.all(err <= bound), f"{ob.name}: {err.max()} past {bound.min()}")
            self.assertGreater(float(np.abs(stored).max()), 0.1)
            # The documented shading from the file = Apply Lighting's per-vertex lighting (prt_lighting).
            lit = np.empty(len(ob.data.vertices) * 4, np.float32)
            ob.data.attributes["prt_lighting"].data.foreach_get("color", lit)
            ref = np.maximum(lit.reshape(-1, 4)[vid, :3].astype(np.float64), 0)     # the material's clamp
            got = doc_shading(t, ext, root)
            L = np.abs(np.reshape(root["lighting"], (-1, 3))).max() + max(np.abs(root["suns"][0]["flux"]).max(), 40)
            tol = L * bound.max() * ext["values"] + 1e-5
            self.assertLess(float(np.abs(got - ref).max()), tol)
            self.assertGreater(float(ref.max()), 0.2)
            worst[ob.name] = (float(np.abs(got - ref).max() / ref.max()), float(err.max()))
            # The file's material is the user's; the .blend keeps its PRT material.
            self.assertEqual(js["materials"][prim["material"]]["name"], ob.data.materials[0].name.split(" PRT")[0])
            self.assertIn(" PRT ", ob.material_slots[0].material.name)
        print(f"\n[gltf] vertex {mode}: shading error relative to the maximum / largest value error {worst}; "
              f"{os.path.getsize(path)} bytes")
        # The object without a bake: as the exporter writes it without PRT Bake.
        (pp,) = self.primitives_of(js, "Plain")
        self.assertNotIn(NAME, pp.get("extensions") or {})
        scene.prt.gltf_export = False
        js0, binary0, _r, _p = self.export(f"vertex_{mode}_off.glb")
        scene.prt.gltf_export = True
        self.assertNotIn(NAME, js0.get("extensionsUsed", []))
        (pp0,) = self.primitives_of(js0, "Plain")
        self.assertEqual(set(pp["attributes"]), set(pp0["attributes"]))
        for key in pp["attributes"]:
            np.testing.assert_array_equal(accessor(js, binary, pp["attributes"][key])[0],
                                          accessor(js0, binary0, pp0["attributes"][key])[0])
        self.check_ibl(js, root)
        self.check_reimport(path, js, binary, baked)

    def check_ibl(self, js, root):
        ibl = js["extensions"]["EXT_lights_image_based"]["lights"][0]
        self.assertEqual(js["scenes"][js.get("scene", 0)]["extensions"]["EXT_lights_image_based"]["light"], 0)
        self.assertEqual(len(ibl["specularImages"][0]), 6)
        c = np.array(ibl["irradianceCoefficients"])
        self.assertEqual(c.shape, (9, 3))
        rng = np.random.default_rng(5)
        d = rng.normal(size=(50, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)              # Blender directions
        g = np.stack([d[:, 0], d[:, 2], -d[:, 1]], 1)               # the same in glTF's frame
        A = np.array([math.pi] + [2 * math.pi / 3] * 3 + [math.pi / 4] * 5)
        L = np.reshape(root["lighting"], (-1, 3))[:9]
        ref = cs_basis(d) @ (A[:, None] * L)                        # E(n) = integral L max(n.w, 0)
        np.testing.assert_allclose(ibl_basis_no_phase(g) @ c, ref, atol=1e-5)

    def check_reimport(self, path, js, binary, baked):
        """Blender's importer brings the attributes back (as 8-bit sRGB byte colors: its own storage of normalized
        16-bit VEC4): the decoded transfer within that storage's step of the file's."""
        names = {ob.name: self.stored_flat(ob)[0] for ob in baked}
        exts = {ob.name: self.primitives_of(js, ob.name)[0]["extensions"][NAME] for ob in baked}
        before = set(self.bpy.data.objects)
        self.assertEqual(self.bpy.ops.import_scene.gltf(filepath=path), {'FINISHED'})
        new = [ob for ob in self.bpy.data.objects if ob not in before and ob.type == 'MESH']
        checked = 0
        for ob in new:
            base = next((n for n in names if ob.name.startswith(n)), None)
            if base is None:
                continue
            ext = exts[base]
            cols = []
            for a in ext["attributes"]:
                attr = ob.data.attributes[a]
                v = np.empty(len(ob.data.vertices) * 4, np.float32)
                attr.data.foreach_get("color", v)
                cols.append(v.reshape(-1, 4))
            t = np.concatenate(cols, 1) * np.array(ext["decode"]["scale"]) + np.array(ext["decode"]["offset"])
            co = np.array([v.co[:] for v in ob.data.vertices])
            ref_ob = self.bpy.data.objects[base]
            co0 = np.array([v.co[:] for v in ref_ob.data.vertices])
            vid = ((co[:, None] - co0[None]) ** 2).sum(-1).argmin(1)
            err = np.abs(t - names[base][vid])
            self.assertTrue(np.all(err <= 0.0055 * np.array(ext["decode"]["scale"]) + 1e-6), err.max())
            self.assertEqual(ob.data.materials[0].name.split(".")[0], base.lower())
            checked += 1
        self.assertEqual(checked, 2)

    def test_shadowed_scalar(self):
        self.run_mode('SHADOWED', 1)

    def test_interreflected_rgb(self):
        self.run_mode('INTERREFLECTED', 3)


def lookup_tiles(js, binary, tiles, R, uv, cache):
    """The documented lookup of every tile in ``tiles`` (of an R x R grid) at ``uv``, side by side."""
    return np.concatenate([doc_lookup(decode_tile(js, binary, tile, cache), tile["x"], tile["y"], R, uv)
                           for tile in tiles], 1)


def texel_centres(R):
    i, j = np.meshgrid(np.arange(R), np.arange(R))
    return np.stack([(i.ravel() + 0.5) / R, (j.ravel() + 0.5) / R], 1)


class LightMapExportTest(GltfCase):
    R = 32

    def test_light_map(self):
        scene = self.lit_scene()
        ground = plane_with_uv("Ground", size=4.0)
        ground.data.materials.append(sup.diffuse_material("ground", (0.7, 0.6, 0.5)))
        sup.grid("Roof", size=1.0, cuts=2, location=(0.2, 0.1, 0.8), mat=sup.diffuse_material("roof"))
        sup.select_only([ground])
        r = self.bpy.ops.prt.bake_transfer(order=3, samples=64, mode='INTERREFLECTED', bounces=1, target='TEXELS',
                                           resolution=self.R)
        self.assertEqual(r, {'FINISHED'})
        meta = self.images.read_meta(ground.data)
        self.assertTrue(meta["byte_tiles"] and int(meta["edge_tiles"]), "16-bit, 8-bit and edge tiles")
        self.assertEqual(self.bpy.ops.prt.setup_shading(), {'FINISHED'})
        sup.select_only([ground])
        self.assertEqual(self.bpy.ops.prt.apply_lighting(), {'FINISHED'})
        js, binary, report, path = self.export("lightmap.glb")
        root = js["extensions"][NAME]
        self.check_root(root, scene)
        (prim,) = self.primitives_of(js, "Ground")
        ext = prim["extensions"][NAME]
        cache = {}
        stored, meta, err, bound = self.check_tiles(js, binary, prim, ext, ground, cache)
        E = self.check_edges(js, binary, ext, meta, cache)
        lit, img = self.check_shading(js, binary, ext, root, stored, bound, ground, cache)
        self.check_uv_map(js, binary, prim, ext, ground, meta)
        print(f"\n[gltf] light map: largest 16-bit error {err.max():.2e}; shading vs Apply Lighting "
              f"{np.abs(lit - self.images.image_pixels(img)[:, :3]).max():.2e}; {os.path.getsize(path)} bytes")
        self.check_edges_against_cycles(js, binary, ext, E, root, ground, cache)
        self.assertEqual(self.bpy.ops.import_scene.gltf(filepath=path), {'FINISHED'})
        imported = [o for o in self.bpy.data.objects if o.name.startswith("Ground.")]
        self.assertEqual(len(imported), 1)
        self.assertEqual(len(imported[0].data.uv_layers), len(ground.data.uv_layers))

    def check_tiles(self, js, binary, prim, ext, ground, cache):
        """The primitive's layout and NEAREST samplers; its 16-bit tiles equal the store within their quantisation:
        (stored values, meta, errors, bounds)."""
        R = self.R
        self.assertEqual((ext["target"], ext["resolution"], ext["channels"], ext["values"]), ("TEXELS", R, 3, 33))
        self.assertIn(f"TEXCOORD_{ext['texCoord']}", prim["attributes"])
        self.assertEqual(len(ext["tiles"]), 11)          # 33 values and the sun's gradient (9): 42 values
        self.assertEqual({t["encoding"] for t in ext["tiles"]}, {"U16", "U8"})
        for t in ext["tiles"] + ext["edges"]["tiles"]:
            for key in ("texture", "textureLow"):
                if key in t:
                    s = js["samplers"][js["textures"][t[key]]["sampler"]]
                    self.assertEqual((s["magFilter"], s["minFilter"], s["wrapS"]), (9728, 9728, 33071))
        got = tile_values(js, binary, ext["tiles"], R, cache)[:, :33]
        values, meta = self.images.read_transfer(self.bpy, ground.data)
        stored = values[:, :33].astype(np.float64)
        scale = np.concatenate([np.array(t["scale"]) if t["encoding"] == "U16" else np.zeros(4) for t in ext["tiles"]])
        bound = scale[:33] / 131070 + 1e-6 * np.abs(stored) + 1e-7
        err = np.abs(got - stored)
        self.assertTrue(np.all(err <= bound), f"{err.max()} (16-bit bound {scale.max() / 131070})")
        return stored, meta, err, bound

    def check_edges(self, js, binary, ext, meta, cache):
        """The sun-edge tiles equal the store's own decode of its edge tiles; returns the extension's edges."""
        split = self.images.atlas_of(meta)
        pixels = [self.images.image_pixels(self.bpy.data.images[n]) for n in meta["images"]]
        es, eo = self.images.edge_decode_of(meta)
        edges_ref = split.unpack_edges(pixels, es, eo)
        E = ext["edges"]
        self.assertEqual((E["factor"], E["resolution"]), (int(meta["edge_factor"]), self.R * int(meta["edge_factor"])))
        edges = tile_values(js, binary, E["tiles"], E["resolution"], cache)
        np.testing.assert_allclose(edges, edges_ref, atol=1e-6)
        self.assertGreater(float(np.abs(edges_ref).max()), 0.01)
        return E

    def check_shading(self, js, binary, ext, root, stored, bound, ground, cache):
        """Shading at the texel centres through the documented lookup = Apply Lighting's texels; between texel
        centres and at the UV's edges the lookup is the material's (bilinear over the store's texels)."""
        R = self.R
        t = lookup_tiles(js, binary, ext["tiles"], R, texel_centres(R), cache)
        lit = doc_shading(t, ext, root)
        img = self.bpy.data.images[ground.name + " PRT lighting"]
        ref = np.maximum(self.images.image_pixels(img)[:, :3].astype(np.float64), 0)
        self.assertGreater(float(ref.max()), 0.2)
        np.testing.assert_allclose(lit, ref, rtol=1e-3, atol=2e-4)
        uvr = np.random.default_rng(2).uniform(-0.05, 1.05, (500, 2))
        t = lookup_tiles(js, binary, ext["tiles"], R, uvr, cache)[:, :33]
        grid = stored.reshape(R, R, 33)
        ref = doc_lookup(np.pad(grid, ((0, 1), (0, 1), (0, 0)), mode='edge'), 0, 0, R, uvr)
        np.testing.assert_allclose(t, ref, atol=float(bound.max()) * 2 + 1e-6)
        return lit, img

    def check_uv_map(self, js, binary, prim, ext, ground, meta):
        """The UV map is the exported TEXCOORD (glTF v = 1 - Blender v); the user's material is exported."""
        tc, _a = accessor(js, binary, prim["attributes"][f"TEXCOORD_{ext['texCoord']}"])
        uvb = np.array([d.uv[:] for d in ground.data.uv_layers[meta["uv_map"]].data])
        got_uv = np.stack([tc[:, 0], 1 - tc[:, 1]], 1)
        self.assertLess(float(np.abs(got_uv[:, None] - uvb[None]).sum(-1).min(1).max()), 1e-6)
        self.assertEqual(js["materials"][prim["material"]]["name"], "ground")

    def check_edges_against_cycles(self, js, binary, ext, E, root, ground, cache):
        """With the sun edges, at the edge grid's texel centres: the documented formula = Cycles' render of the PRT
        material itself (an Emit bake of its Cycles output, over the albedo)."""
        RF = E["resolution"]
        uvf = texel_centres(RF)
        t = lookup_tiles(js, binary, ext["tiles"], self.R, uvf, cache)
        d = lookup_tiles(js, binary, E["tiles"], RF, uvf, cache)
        with_edges = doc_shading(t, ext, root, edges=d)
        without = doc_shading(t, ext, root)
        cycles = cycles_emit_bake(ground, RF, samples=1) / np.array([0.7, 0.6, 0.5])
        gap = np.abs(with_edges - cycles)
        self.assertLess(float(gap.max()), 2e-3 * float(cycles.max()), "the documented formula against Cycles")
        self.assertGreater(float(np.abs(without - cycles).max()), 20 * float(gap.max()), "the edges matter here")
        print(f"[gltf] light map with sun edges vs Cycles' render of the PRT material: {gap.max() / cycles.max():.2e} "
              f"of the peak (without the edges {np.abs(without - cycles).max() / cycles.max():.2e})")


class DaytimeExportTest(GltfCase):
    def test_keys(self):
        scene = self.lit_scene()
        scene.render.fps, scene.render.fps_base = 24, 1.0
        k1, k2 = COEFFS * 0.5, COEFFS * 2.0
        self.daytime.keyframe(1, k1, sun_fluxes=[SUN_FLUX * 0.1])
        self.daytime.keyframe(11, k2, sun_fluxes=[SUN_FLUX])
        js, binary, report, _path = self.export("daytime.glb")
        root = js["extensions"][NAME]
        keys = root["daytime"]["keys"]
        self.assertEqual([k["frame"] for k in keys], [1.0, 11.0])
        self.assertAlmostEqual(keys[1]["time"], 11 / 24)
        np.testing.assert_allclose(np.reshape(keys[0]["lighting"], (-1, 3)), k1, atol=1e-6)
        np.testing.assert_allclose(np.reshape(keys[1]["lighting"], (-1, 3)), k2, atol=1e-6)
        np.testing.assert_allclose(keys[1]["sunFlux"], [SUN_FLUX], atol=1e-6)
        self.assertEqual({k["interpolation"] for k in keys}, {"LINEAR"})
        for f in (0.0, 3.5, 6.0, 12.0):                            # the doc's interpolation = the group's F-curves
            L, S = self.fmt.interpolate_keys(keys, f)
            np.testing.assert_allclose(L, self.daytime.lighting_at(f), atol=1e-6)
            np.testing.assert_allclose(S, self.daytime.suns_at(f, 1), atol=1e-6)
        self.assertEqual(root["frame"], 0.0)                        # the exporter's frame
        np.testing.assert_allclose(np.reshape(root["lighting"], (-1, 3)), k1, atol=1e-6)


class BadInputTest(GltfCase):
    def test_stale_and_unexportable(self):
        self.lit_scene()
        a = sup.grid("A", size=2.0, cuts=4, mat=sup.diffuse_material("a"))
        b = sup.grid("B", size=2.0, cuts=4, location=(3, 0, 0), mat=sup.diffuse_material("b"))
        sup.select_only([a, b])
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=2, samples=16, mode='SHADOWED'), {'FINISHED'})
        a.location.z += 0.5                                       # A's bake is now out of date
        self.bpy.context.view_layer.update()
        js, _b, report, _p = self.export("stale.glb")
        (pa,) = self.primitives_of(js, "A")
        self.assertIn("out of date", pa["extensions"][NAME]["stale"])
        self.assertTrue(any("'A' is out of date" in m for _lvl, m in report), report)
        old = self.fmt.MAX_ORDER
        self.fmt.MAX_ORDER = 1                                    # a bake the format "cannot hold"
        try:
            js, _b, report, _p = self.export("refused.glb")
        finally:
            self.fmt.MAX_ORDER = old
        for name in ("A", "B"):
            (p,) = self.primitives_of(js, name)
            self.assertNotIn(NAME, p.get("extensions") or {})
            self.assertFalse([k for k in p["attributes"] if k.startswith("_PRT")])
        self.assertTrue(any("'B' exported without its bake" in m and "order 2" in m for _l, m in report), report)
        self.assertIn(NAME, js["extensionsUsed"])                # the lighting still is


class MaterialSwapTest(GltfCase):
    """The export swaps Set Up's PRT copies for the user's materials; should the exporter fail before its post-export
    callback, the next save puts them back: a saved file never holds the swap."""

    def test_swap_put_back_on_save(self):
        self.lit_scene()
        a = sup.grid("A", size=2.0, cuts=2, mat=sup.diffuse_material("a"))
        sup.select_only([a])
        self.assertEqual(self.bpy.ops.prt.bake_transfer(order=2, samples=16, mode='SHADOWED'), {'FINISHED'})
        self.assertEqual(self.bpy.ops.prt.setup_shading(), {'FINISHED'})
        prt = a.material_slots[0].material
        self.assertIn(" PRT ", prt.name)
        settings = {'gltf_attributes': False}
        self.ops_gltf.glTF2_pre_export_callback(settings)          # the exporter then fails: no post callback
        self.assertEqual(a.material_slots[0].material.name, "a")
        self.assertTrue(settings['gltf_attributes'])
        self.bpy.ops.wm.save_as_mainfile(filepath=harness.tmp_path("swap.blend"), copy=True)
        self.assertEqual(a.material_slots[0].material, prt)
        settings = {'gltf_attributes': False}
        self.ops_gltf.glTF2_pre_export_callback(settings)
        self.assertEqual(a.material_slots[0].material.name, "a")
        self.ops_gltf.glTF2_post_export_callback(settings)         # the normal path
        self.assertEqual(a.material_slots[0].material, prt)
        self.assertFalse(settings['gltf_attributes'])              # the user's setting back


class HookRegistrationTest(GltfCase):
    """What the exporter looks up on the add-on's top-level module, and the exporter sidebar's checkbox."""

    def test_top_level_names_and_panel(self):
        addon = harness.ensure_addon()
        for name in ("glTF2ExportUserExtension", "glTF2_pre_export_callback", "glTF2_post_export_callback",
                     "draw_export"):
            self.assertTrue(callable(getattr(addon, name, None)), name)
        drawn = []

        class Layout:
            use_property_split = True
            active = True

            def panel(self, idname, default_closed=False):
                return Layout(), Layout()

            def prop(self, data, name, text=None):
                drawn.append((data, name))

            def label(self, text=""):
                drawn.append(("label", text))

        scene = harness.reset()
        addon.draw_export(type("C", (), {"scene": scene})(), Layout())
        self.assertIn((scene.prt, "gltf_export"), drawn)
        self.assertTrue(scene.prt.gltf_export)                 # on by default


class GlossyPlanTest(unittest.TestCase):
    """A PRT copy's glossy part read back for the export (``glossy_params``): the SH path as Set Up built it, and a
    prefiltered-image material exported as the SH path at the sharpest roughness its order holds."""

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.params = harness.addon_module("bake.shading.glossy_params")
        cls.glossy = harness.addon_module("bake.shading.glossy")

    def prt_copy(self, layout, **inputs):
        b = sup.bpy()
        harness.reset()
        orig = b.data.materials.new("Sharp metal")
        if b.app.version < (5, 0, 0):
            orig.use_nodes = True
        bsdf = orig.node_tree.nodes["Principled BSDF"]
        for k, v in inputs.items():
            bsdf.inputs[k].default_value = v
        prt = orig.copy()
        prt["prt_original"], prt["prt_layout"] = orig, layout
        return prt

    def test_image_plan_exported_as_sh(self):
        prt = self.prt_copy("8:3:s1:g8r0.200e", Metallic=1.0, Roughness=0.2)
        plan, approximated = self.params.material_plan(prt)
        self.assertEqual(approximated, 0.2)
        self.assertEqual(plan.roughness, self.glossy.sharpest_roughness(8))
        meta = {"order": 8, "channels": 3, "suns": 1, "mode": "INTERREFLECTED", "sun_directions": [0.0, 0.0, 2.0]}
        out = self.params.parameters(plan, 'TEXELS', meta, approximated=approximated)
        self.assertEqual(out["approximated"]["roughness"], 0.2)
        self.assertEqual(out["occlusion"]["order"], self.glossy.texel_occlusion_order(8, 3, 1))
        self.assertEqual([l["f0"] for l in out["layers"]], ["baseColor"])
        self.assertEqual(out["suns"], [{"column": 0, "direction": [0.0, 0.0, 1.0], "bounced": 0.0}])
        self.assertTrue(out["fillOccluded"])

    def test_sh_plan_read_back(self):
        prt = self.prt_copy("3:1:g3x2r0.600", Metallic=0.0, Roughness=0.6)
        plan, approximated = self.params.material_plan(prt)
        self.assertIsNone(approximated)
        self.assertEqual((plan.order, plan.lobes, plan.roughness, plan.metallic), (3, 2, 0.6, 0.0))
        out = self.params.parameters(plan, 'VERTICES', {"order": 3, "channels": 1, "mode": "UNSHADOWED"})
        self.assertNotIn("occlusion", out)
        self.assertEqual((len(out["lobes"]), len(out["lobes"][0]["g"])), (2, 2))
        self.assertAlmostEqual(out["layers"][0]["f0"][0], 0.04, places=6)
        self.assertIsNone(self.params.material_plan(self.prt_copy("3:1"))[0])     # no glossy part


class FormatTest(unittest.TestCase):
    """The numpy layer alone."""

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.fmt = harness.addon_module("bake.export.format")

    def test_u16_round_trip_bound(self):
        rng = np.random.default_rng(0)
        v = rng.normal(size=(1000, 6)) * [1, 0.01, 100, 0, 1e-6, 3]
        codes, scale, offset = self.fmt.quantise_u16(v)
        back = self.fmt.dequantise_u16(codes, scale, offset)
        self.assertTrue(np.all(np.abs(back - v) <= self.fmt.u16_error_bound(scale) + 1e-7 * np.abs(v) + 1e-12))
        hi, lo = self.fmt.split_u16(codes)
        np.testing.assert_array_equal(self.fmt.join_u16(hi, lo), codes)

    def test_frames(self):
        d = np.array([0.1, 0.2, 0.97])
        np.testing.assert_allclose(self.fmt.gltf_direction(d), [0.1, 0.97, -0.2])
        np.testing.assert_allclose(self.fmt.blender_direction(self.fmt.gltf_direction(d)), d)

    def test_glossy_worked_example(self):
        """docs/gltf.md's glossy worked example, by format.shade_glossy."""
        z = lambda c, n=7: [c] + [0.0] * (n - 1)      # noqa: E731
        gl = {"roughness": 0.5, "order": 2, "muMin": 0.05, "metallic": 0.0,
              "layers": [{"weight": 1.0, "f0": [0.04] * 3, "A": z(0.6), "B": z(0.05), "M": z(0.2), "Eavg": 0.85,
                          "sAvg": 0.05, "fresnel": z(0.01, 9)}],
              "lobes": [{"t": z(0.9), "g": [z(0.7)]}], "occlusion": {"order": 2, "t": z(0.8), "g": [z(0.8)]},
              "fillOccluded": False, "suns": [{"column": 0, "direction": [0.0, 0.6, 0.8], "bounced": 0.0}]}
        ext = {"order": 2, "channels": 1, "columns": [{"sun": 0}, {"flux": [40, 40, 40]}], "emission": False,
               "glossy": gl}
        t = np.array([[0.36, 7.6e-7, 0.30, 7.6e-7, 0.35, 0.0050001]])
        L = np.zeros((4, 3))
        L[0], L[2] = [1.0, 1.1, 1.3], [0.5, 0.5, 0.6]
        sun = np.array([[2.6, 2.34, 1.95]])
        lit = self.fmt.shade(t, ext, L, sun)
        albedo = np.array([[0.7, 0.6, 0.5]])
        weight, spec = self.fmt.shade_glossy(t, ext, L, np.r_[sun, [[40.0, 40, 40]]], [[0, 0, 1.0]], [[0.6, 0, 0.8]],
                                             albedo, lit)
        np.testing.assert_allclose(weight, [0.92488], atol=1e-5)
        np.testing.assert_allclose(spec[0], [0.043034, 0.044042, 0.048759], atol=1e-6)
        np.testing.assert_allclose(albedo * lit * weight[:, None] + spec, [[1.09185, 0.91250, 0.75652]], atol=1e-5)

    def test_glossy_empty_lists_left_out(self):
        """The exporter drops empty lists from extensions: an order-1 occlusion without "g", no "suns"."""
        z = [0.5] + [0.0] * 6
        gl = {"roughness": 0.5, "order": 1, "muMin": 0.05, "metallic": 1.0,
              "layers": [{"weight": 1.0, "f0": "baseColor", "A": z, "B": z, "M": z, "Eavg": 0.9, "sAvg": 0.05,
                          "fresnel": [0.0] * 9}],
              "lobes": [{"t": z}], "occlusion": {"order": 1, "t": z}, "fillOccluded": False}
        ext = {"order": 1, "channels": 1, "columns": [], "emission": False, "glossy": gl}
        t = np.array([[0.2]])
        L = np.array([[1.0, 1.0, 1.0]])
        weight, spec = self.fmt.shade_glossy(t, ext, L, np.zeros((0, 3)), [[0, 0, 1.0]], [[0, 0, 1.0]],
                                             [[0.5, 0.5, 0.5]], self.fmt.shade(t, ext, L))
        occ = min(0.2 * 0.282095 / (1 / (4 * math.pi)), 1.0)
        np.testing.assert_allclose(spec[0], (0.5 * 0.5 + 0.5) * (1 + 0.5 * (0.5 + 0.5 * 0.05) * 0.9 /
                                   (1 - (0.5 + 0.5 * 0.05) * 0.1)) * 0.282095 * occ, rtol=1e-5)   # y_0 to 6 digits
        self.assertEqual(weight[0], 0.0)

    def test_png_reads_back(self):
        rng = np.random.default_rng(1)
        codes = rng.integers(0, 256, (7, 5, 4)).astype(np.uint8)
        codes[3:] = codes[2]                                      # smooth rows: other filters
        np.testing.assert_array_equal(bottom_up(decode_png(self.fmt.png_bytes(codes))), codes)


if __name__ == "__main__":
    unittest.main()
