"""Bakes own their data: re-bakes after Set Up measure the user's materials, copies and renames keep every bake's
data (the cases of the "bakes own their data" issue, each failing before its fix)."""

import unittest

import numpy as np

import harness
import test_bake_support as sup
import test_robustness_support as R
from test_eevee import uv_grid


class OwnershipCase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        cls.T = harness.addon_module("bake.transfer.engine")
        cls.VS = harness.addon_module("bake.store.vertex_store")
        cls.images = harness.addon_module("bake.store.images")
        cls.lm = harness.addon_module("bake.transfer.lightmap")
        cls.texel_store = harness.addon_module("bake.store.texel_store")

    def setUp(self):
        self.scene = harness.reset()
        sup.setup_world(self.scene)
        self.ground = uv_grid("Ground", (0, 0, 0), sup.diffuse_material("ground", (0.8, 0.8, 0.8)))
        self.ground.scale = (4, 4, 1)
        self.sphere = sup.uv_sphere("Sphere", 0.5, (0, 0, 0.6), mat=sup.diffuse_material("red", (0.8, 0.2, 0.1)))
        sup.bpy().context.view_layer.update()

    def bake(self, objs, **kw):
        b = sup.bpy()
        sup.select_only(objs)
        args = dict(mode='INTERREFLECTED', order=3, samples=32, bounces=1, adaptive=False, denoise=False)
        args.update(kw)
        out = []
        with R.captured_output(out):          # the operator's reports go through sys.stdout, which pytest replaces
            self.assertEqual(b.ops.prt.bake_transfer(**args), {'FINISHED'})
        self.assertIn("Baked", out[0])        # the report is there to be read
        return out[0]


class TestRebakeAfterSetUp(OwnershipCase):
    def test_rebake_measures_the_original_materials(self):
        """Was a bug (bake/scene/albedo.py, bake/scene/geometry.py): after Set Up an Interreflected re-bake measured the PRT
        materials (emission shaders) as the scene's materials: the lighting was baked into itself (with the world
        at strength 0 the ground still got light) and light maps warned of emitters. Now the re-bake is the same
        bake as before Set Up, value for value."""
        b = sup.bpy()
        self.bake([self.ground, self.sphere])
        before = self.VS.read_transfer(self.ground.data)[0].copy(), self.VS.read_transfer(self.sphere.data)[0].copy()
        sup.select_only([self.ground, self.sphere])
        self.assertEqual(b.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        self.assertTrue(all(s.material.get("prt_layout") for s in self.ground.material_slots))
        log = self.bake([self.ground, self.sphere])
        self.assertNotIn("emit", log.lower())
        np.testing.assert_array_equal(self.VS.read_transfer(self.ground.data)[0], before[0])
        np.testing.assert_array_equal(self.VS.read_transfer(self.sphere.data)[0], before[1])
        # With no light at all nothing is lit: nothing of the old lighting comes back through the materials.
        self.scene.prt.strength = 0.0
        sup.select_only([self.ground, self.sphere])
        self.bake([self.ground, self.sphere])
        sup.select_only([self.ground, self.sphere])
        self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
        self.assertEqual(float(np.abs(sup.prt_lighting(self.ground)).max()), 0.0)

    def test_light_map_rebake_after_set_up(self):
        """The same on a light map (Target Auto: the ground to texels, the sphere, without a UV map, to vertices):
        no false "emitters' light is left out", the same light map."""
        b = sup.bpy()
        both = [self.ground, self.sphere]
        self.bake(both, target='AUTO', resolution=16, texel_density=0.0)
        self.assertTrue(self.texel_store.is_baked(self.ground.data))
        before = self.texel_store.read_transfer(self.ground.data)[0].copy()
        sup.select_only(both)
        self.assertEqual(b.ops.prt.setup_shading(glossy=False), {'FINISHED'})
        log = self.bake(both, target='AUTO', resolution=16, texel_density=0.0)
        self.assertNotIn("emit", log.lower())
        np.testing.assert_array_equal(self.texel_store.read_transfer(self.ground.data)[0], before)


class TestLightMapOwnership(OwnershipCase):
    """Light-map images belong to their bake's id, never to an object's name."""

    def light_map(self, obj):
        return self.texel_store.read_transfer(obj.data)[0].copy()

    def bake_map(self, objs, **kw):
        return self.bake(objs, **dict(dict(mode='SHADOWED', target='TEXELS', resolution=16, texel_density=0.0), **kw))

    def prt_images(self):
        """The images the add-on made (by their bake id: on Blender 4.2 a long object name cuts "PRT" off)."""
        return sorted(i.name for i in sup.bpy().data.images if "PRT" in i.name or i.get(self.images.UID_KEY))

    def copy(self, obj, name):
        b = sup.bpy()
        dup = obj.copy()
        dup.data = obj.data.copy()          # Shift+D (or Make Single User): the mesh's metadata comes along
        dup.name = name
        b.context.scene.collection.objects.link(dup)
        b.context.view_layer.update()
        return dup

    def test_a_copy_never_deletes_the_original_light_map(self):
        """Was a bug (bake/store/images.py clear, commit): a copied mesh carried the original's image list, and clearing
        or baking the copy removed the original's images ("light-map image ... is missing")."""
        b = sup.bpy()
        self.bake_map([self.ground])
        original = self.light_map(self.ground)
        dup = self.copy(self.ground, "Ground copy")
        np.testing.assert_array_equal(self.light_map(dup), original)        # the copy reads the shared images
        sup.select_only([dup])
        self.assertEqual(b.ops.prt.clear_transfer(), {'FINISHED'})
        np.testing.assert_array_equal(self.light_map(self.ground), original)
        dup2 = self.copy(self.ground, "Ground copy 2")
        dup2.location.x += 10.0                                            # away from the sphere: another bake
        self.bake_map([dup2])
        np.testing.assert_array_equal(self.light_map(self.ground), original)
        self.assertFalse(np.array_equal(self.light_map(dup2), original))
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.clear_transfer(), {'FINISHED'})
        self.assertTrue(self.texel_store.is_baked(dup2.data))
        self.light_map(dup2)                                                # its images are still there

    def test_a_rename_keeps_the_light_map(self):
        """Was a bug (bake/store/images.py commit): images were found by object name, so after renaming a baked object,
        baking a new object with the old name overwrote the renamed object's light map."""
        b = sup.bpy()
        self.bake_map([self.ground])
        original = self.light_map(self.ground)
        self.ground.name = "Renamed ground"
        new = uv_grid("Ground", (10, 0, 0), sup.diffuse_material("other", (0.5, 0.5, 0.5)))
        b.context.view_layer.update()
        self.bake_map([new], resolution=8)
        np.testing.assert_array_equal(self.light_map(self.ground), original)
        self.assertEqual(self.light_map(new).shape[0], 64)
        self.bake_map([self.ground])                                       # re-baking the renamed one leaks nothing
        named = [n for ob in (self.ground, new) for n in self.images.read_meta(ob.data)["images"]]
        self.assertEqual(len(named), 4)                     # each bake: its half-float atlas and its 8-bit one
        self.assertEqual(self.prt_images(), sorted(named))

    def test_long_names_do_not_leak(self):
        """Names past Blender's 63 bytes are cut: the stored names are the ones the images got, so re-bakes leak no
        ".001" images (reported with 250-byte names; with this 84-byte name the code before the bake ids passed
        too, so this guards the rule rather than reproducing the report)."""
        self.ground.name = "Größe " * 12                   # 84 bytes of UTF-8: Blender 4.2 keeps 63 (5.0: 255)
        for _ in range(3):
            self.bake_map([self.ground])
            self.light_map(self.ground)
        named = self.images.read_meta(self.ground.data)["images"]
        self.assertEqual(len(named), 2)                     # the half-float atlas and the 8-bit one
        self.assertEqual(self.prt_images(), sorted(named))

    def test_clear_and_vertex_bake_remove_the_lighting_image(self):
        """Clear (and a vertex bake replacing the light map) leave no Apply Lighting image with its fake user."""
        b = sup.bpy()
        self.bake_map([self.ground])
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
        self.assertIn("Ground PRT lighting", self.prt_images())
        self.bake_map([self.ground], target='VERTICES')
        self.assertEqual(self.prt_images(), [])
        self.bake_map([self.ground])
        sup.select_only([self.ground])
        self.assertEqual(b.ops.prt.apply_lighting(), {'FINISHED'})
        self.assertEqual(b.ops.prt.clear_transfer(), {'FINISHED'})
        self.assertEqual(self.prt_images(), [])


class TestExplicitArguments(OwnershipCase):
    """A script's explicit argument wins over the scene's settings, and so does what it implies."""

    def test_explicit_order_is_a_fixed_order(self):
        """Was a bug (bake/state/props.py seed_operator): world_to_sh(order=5) converted at an automatic order when the
        scene's Auto Order was on (the default)."""
        b = sup.bpy()
        lighting = harness.addon_module("bake.lighting.lighting")
        self.scene.prt.auto_order = True
        self.assertEqual(b.ops.prt.world_to_sh(order=5), {'FINISHED'})
        self.assertEqual(lighting.lighting_order(self.scene), 5)
        self.assertTrue(self.scene.prt.auto_order, "the scene's setting is left as it was")

    def test_explicit_resolution_is_no_texel_density(self):
        """Was a bug: bake_transfer(target='TEXELS', resolution=64) baked 120 x 120 because the scene's Texels per
        Metre (20) won."""
        self.scene.prt.bake_texel_density = 20.0
        self.bake([self.ground], mode='SHADOWED', target='TEXELS', resolution=24)
        self.assertEqual(self.images.read_meta(self.ground.data)["resolution"], 24)
        self.bake([self.ground], mode='SHADOWED', target='TEXELS', resolution=24, texel_density=4.0)
        self.assertEqual(self.images.read_meta(self.ground.data)["resolution"], 16, "both given: the density")


class TestLightMapBookkeeping(OwnershipCase):
    def test_bake_out_of_date_keeps_the_light_map(self):
        """Was a bug (operators/bake.py Bake Out-of-Date): it re-baked with the scene's Target, silently turning a
        light map into a vertex bake when the scene's Target differed from the one the bake used."""
        b = sup.bpy()
        self.bake([self.ground], mode='SHADOWED', target='TEXELS', resolution=24, texel_density=0.0)
        self.scene.prt.bake_target = 'VERTICES'
        self.scene.prt.bake_texel_density = 20.0
        self.ground.location.x += 0.5                      # out of date: moved
        b.context.view_layer.update()
        with R.captured_output([]):
            self.assertEqual(b.ops.prt.bake_stale(), {'FINISHED'})
        meta = self.images.read_meta(self.ground.data)
        self.assertIsNotNone(meta, "still a light map")
        self.assertEqual(meta["resolution"], 24)
        self.assertNotIn("prt_t0", self.ground.data.attributes)

    def test_glossy_set_up_of_a_light_map_gives_it_its_glossy_part(self):
        """Was silent, then said so: Set Up with Glossy on a light-mapped object with a shiny material shaded it
        diffuse. Now it gets its glossy part, read from the light map (tests/test_glossy_lightmap.py checks its
        values against Cycles)."""
        b = sup.bpy()
        shading = harness.addon_module("bake.shading.material")
        mat = self.ground.material_slots[0].material
        tree = mat.node_tree
        tree.nodes.clear()
        out = tree.nodes.new('ShaderNodeOutputMaterial')
        bsdf = tree.nodes.new('ShaderNodeBsdfPrincipled')
        bsdf.inputs["Metallic"].default_value = 1.0
        tree.links.new(bsdf.outputs[0], out.inputs["Surface"])
        self.bake([self.ground], mode='SHADOWED', target='TEXELS', resolution=16, texel_density=0.0)
        warnings = shading.setup([self.ground], glossy=True)
        self.assertFalse(any("shaded diffuse" in w for w in warnings), warnings)
        nodes = self.ground.material_slots[0].material.node_tree.nodes
        self.assertIsNotNone(nodes.get("PRT Glossy"))
        self.assertIsNotNone(nodes.get("PRT Glossy Emission Eevee"), "the Eevee output has its glossy part too")
        self.assertEqual(shading.setup([self.ground], glossy=True), warnings)       # idempotent
        self.assertEqual(len([m for m in b.data.materials if shading.is_prt_material(m)]), 1)


class TestTargetAuto(OwnershipCase):
    def test_an_object_that_cannot_hold_a_light_map_bakes_to_vertices(self):
        """Was a bug (bake/transfer/targets.py): under Target Auto an object whose evaluated UV map cannot hold a light map
        was refused with "unwrap the mesh again", which cannot help, and the whole bake with it. Now that object
        bakes to vertices, with the reason, and the others as before. (A Solidify rim's zero-area UV faces, the
        case of the bug, are now cured by a UV map made after the modifiers: ``bake.scene.uvnodes``.)"""
        b = sup.bpy()
        panel = uv_grid("Panel", (0, 3, 0.5), sup.diffuse_material("panel"), cuts=2)      # sparse: a light map
        panel.modifiers.new("Solidify", 'SOLIDIFY').thickness = 0.05
        dropped = uv_grid("Dropped", (3, 0, 0.5), sup.diffuse_material("dropped"), cuts=2)
        dropped.modifiers.new("Drop UVs", 'NODES').node_group = _dropping_group()
        b.context.view_layer.update()
        log = self.bake([self.ground, panel, dropped], mode='SHADOWED', target='AUTO', resolution=16,
                        texel_density=0.0)
        self.assertTrue(self.texel_store.is_baked(self.ground.data))
        self.assertTrue(self.texel_store.is_baked(panel.data))
        self.assertIn("'Panel': texels (", log)
        self.assertIn("over a UV map made for it: its UV map 'UVMap' has zero-area faces", log)
        self.assertFalse(self.texel_store.is_baked(dropped.data))
        self.assertTrue(self.VS.is_baked(dropped.data))
        self.assertIn("'Dropped': vertices (its UV map cannot hold a light map", log)
        self.assertIn("drop its UV map 'UVMap'", log)


def _dropping_group():
    """A Geometry Nodes group that removes the attribute "UVMap" (a modifier stack that drops the UV map)."""
    b = sup.bpy()
    g = b.data.node_groups.new("Drop UVs", 'GeometryNodeTree')
    g.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    g.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    gi, go = g.nodes.new('NodeGroupInput'), g.nodes.new('NodeGroupOutput')
    rm = g.nodes.new('GeometryNodeRemoveAttribute')
    rm.inputs["Name"].default_value = "UVMap"
    g.links.new(gi.outputs[0], rm.inputs[0])
    g.links.new(rm.outputs[0], go.inputs[0])
    return g


if __name__ == "__main__":
    unittest.main()
