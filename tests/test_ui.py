"""The sidebar panels, properties and add-on preferences.

Headless there is no region to draw in, so each panel's ``draw`` runs with a stand-in ``self`` whose ``layout`` is a
recording fake of ``bpy.types.UILayout``. The fake checks every call against the real UILayout's RNA (the method
exists, its keyword arguments and enum values such as icons are valid, in this Blender version), that every
``prop(data, name)`` names a property of ``data``, every ``operator(idname)`` a registered operator and every property
set on the returned operator properties a property of that operator. The tests then assert what the panels show.
"""

import math
import os
import unittest
from types import SimpleNamespace

import numpy as np

import harness
import sh

HDRI = os.path.join(harness.DATA, "hdri")

# Operator properties known to lack a tooltip, owned by other files (reported; delete an entry once fixed).
KNOWN_MISSING_DESCRIPTIONS = set()


# ----------------------------------------------------------------------------------------------------------------
# A recording fake UILayout

class Call:
    def __init__(self, layout, method, args, result):
        self.layout, self.method, self.args, self.result = layout, method, args, result

    def __repr__(self):
        return f"{self.method}({self.args})"


class FakeOperatorProperties:
    """What ``layout.operator()`` returns: accepts only the operator's properties, records what is set."""

    def __init__(self, bpy, idname):
        module, name = idname.split(".")
        try:
            rna = getattr(getattr(bpy.ops, module), name).get_rna_type()   # raises for an unregistered operator
        except KeyError:
            raise AssertionError(f"operator {idname!r} is not registered") from None
        object.__setattr__(self, "_rna", rna)
        object.__setattr__(self, "values", {})

    def __setattr__(self, name, value):
        props = self._rna.properties
        if name not in props.keys() or name == "rna_type":
            raise AssertionError(f"operator {self._rna.identifier} has no property {name!r}")
        p = props[name]
        if p.type == 'ENUM' and value not in {e.identifier for e in p.enum_items}:
            raise AssertionError(f"{self._rna.identifier}.{name} = {value!r}: not one of its items")
        if p.type == 'INT' and not p.hard_min <= value <= p.hard_max:
            raise AssertionError(f"{self._rna.identifier}.{name} = {value!r} is out of range")
        self.values[name] = value

    def __getattr__(self, name):
        try:
            return self.values[name]
        except KeyError:
            raise AttributeError(name) from None


class Recorder:
    def __init__(self, bpy):
        self.bpy = bpy
        self.calls = []
        rna = bpy.types.UILayout.bl_rna
        self.functions = {f.identifier: f for f in rna.functions}
        self.attributes = {p.identifier: p for p in rna.properties}
        self.icons = {e.identifier for e in self.functions["label"].parameters["icon"].enum_items}

    def of(self, method):
        return [c for c in self.calls if c.method == method]

    def labels(self):
        return [c.args.get("text", "") for c in self.of("label")]

    def text(self):
        """All label text; wrapped lines join back with a space."""
        return " ".join(self.labels())

    def operators(self):
        return [(c.args["operator"], c.result.values) for c in self.of("operator")]

    def props(self):
        return [(c.args["data"], c.args["property"]) for c in self.of("prop")]

    def prop_call(self, name):
        found = [c for c in self.of("prop") if c.args["property"] == name]
        return found[0] if found else None


class FakeLayout:
    """Accepts the calls and attributes of bpy.types.UILayout (checked against its RNA) and records the calls."""

    def __init__(self, recorder, parent=None):
        object.__setattr__(self, "_rec", recorder)
        object.__setattr__(self, "_parent", parent)
        object.__setattr__(self, "_attrs", {})

    def __setattr__(self, name, value):
        p = self._rec.attributes.get(name)
        if p is None or p.is_readonly:
            raise AssertionError(f"UILayout has no writable attribute {name!r}")
        if p.type == 'ENUM' and value not in {e.identifier for e in p.enum_items}:
            raise AssertionError(f"UILayout.{name} = {value!r}: not one of its items")
        self._attrs[name] = value

    def __getattr__(self, name):
        if name in self._rec.attributes:
            if name in self._attrs:
                return self._attrs[name]
            p = self._rec.attributes[name]
            return getattr(p, "default", None)
        if name not in self._rec.functions:
            raise AssertionError(f"UILayout has no method {name!r}")
        return lambda *args, **kwargs: self._call(name, args, kwargs)

    def effective(self, name, default=True):
        """The layout flag as it applies here: False if this layout or any parent sets it False."""
        node = self
        while node is not None:
            if not node._attrs.get(name, default):
                return False
            node = node._parent
        return True

    def _call(self, method, args, kwargs):
        rec = self._rec
        fn = rec.functions[method]
        inputs = [p for p in fn.parameters if not p.is_output]
        outputs = [p for p in fn.parameters if p.is_output]
        if len(args) > len(inputs):
            raise AssertionError(f"{method}: too many positional arguments")
        bound = {p.identifier: a for p, a in zip(inputs, args)}
        for k, v in kwargs.items():
            if k not in {p.identifier for p in inputs}:
                raise AssertionError(f"UILayout.{method}() has no argument {k!r}")
            if k in bound:
                raise AssertionError(f"{method}: {k!r} given twice")
            bound[k] = v
        for p in inputs:
            if p.is_required and p.identifier not in bound:
                raise AssertionError(f"{method}: missing required argument {p.identifier!r}")
            if p.identifier in bound and p.type == 'ENUM':
                value = bound[p.identifier]
                items = rec.icons if p.identifier == "icon" else {e.identifier for e in p.enum_items}
                values = value if p.is_enum_flag else {value}
                if not set(values) <= items:
                    raise AssertionError(f"{method}({p.identifier}={value!r}): not a valid item")
        self._check_semantics(method, bound)
        result = None
        if method in ("operator", "operator_menu_enum", "operator_enum"):
            result = FakeOperatorProperties(rec.bpy, bound["operator"])
        else:
            layouts = [FakeLayout(rec, self) for p in outputs
                       if getattr(p, "fixed_type", None) is not None and p.fixed_type.identifier == "UILayout"]
            if layouts:
                result = layouts[0] if len(layouts) == 1 else tuple(layouts)
        rec.calls.append(Call(self, method, bound, result))
        return result

    def _check_semantics(self, method, a):
        def has_prop(data, name):
            if data is None or name not in data.bl_rna.properties.keys():
                raise AssertionError(f"{method}: {data!r} has no property {name!r}")
        if method in ("prop", "prop_enum", "prop_menu_enum", "props_enum", "prop_tabs_enum", "prop_with_popover",
                      "prop_decorator", "template_ID", "template_any_ID"):
            has_prop(a["data"], a["property"])
        elif method == "prop_search":
            has_prop(a["data"], a["property"])
            has_prop(a["search_data"], a["search_property"])
        elif method == "template_list":
            if not hasattr(self._rec.bpy.types, a["listtype_name"]):
                raise AssertionError(f"template_list: UIList {a['listtype_name']!r} is not registered")
            has_prop(a["dataptr"], a["propname"])
            has_prop(a["active_dataptr"], a["active_propname"])
        elif method in ("menu", "popover"):
            if not hasattr(self._rec.bpy.types, a.get("menu") or a.get("panel")):
                raise AssertionError(f"{method}: {a} is not registered")


def panel_self(bpy, cls):
    rec = Recorder(bpy)
    return SimpleNamespace(layout=FakeLayout(rec), bl_label=cls.bl_label, bl_idname=cls.bl_idname), rec


class PreferencesSelf:
    """Stands in for the AddonPreferences instance: its properties, with a fake layout."""

    def __init__(self, prefs, layout):
        self.layout = layout
        self._prefs = prefs

    def __getattr__(self, name):
        return getattr(self._prefs, name)


def make_context(bpy, shading='MATERIAL', space=True):
    c = bpy.context
    space_data = SimpleNamespace(type='VIEW_3D', shading=SimpleNamespace(type=shading)) if space else None
    active = c.view_layer.objects.active
    return SimpleNamespace(scene=c.scene, view_layer=c.view_layer, object=active, active_object=active,
                           selected_objects=list(c.selected_objects),
                           window_manager=c.window_manager, preferences=c.preferences, space_data=space_data,
                           region=None, area=None, evaluated_depsgraph_get=c.evaluated_depsgraph_get)


# ----------------------------------------------------------------------------------------------------------------
# Scene helpers

def grid(bpy, scene, name="grid", size=4):
    import bmesh
    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=size - 1, y_segments=size - 1, size=1.0)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj


def constant_world(bpy, scene, value=1.0):
    w = bpy.data.worlds.new("const")
    if bpy.app.version < (5, 0, 0):
        w.use_nodes = True
    w.node_tree.nodes["Background"].inputs["Color"].default_value = (value, value, value, 1.0)
    scene.world = w
    return w


class UICase(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.panels = harness.addon_module("ui.panels")
        cls.preferences = harness.addon_module("ui.preferences")
        cls.transfer = harness.addon_module("bake.transfer.engine")
        cls.vertex_store = harness.addon_module("bake.store.vertex_store")
        cls.daytime = harness.addon_module("bake.lighting.daytime")

    def setUp(self):
        self.scene = harness.reset()
        self.wm = self.bpy.context.window_manager
        self.wm.prt_progress = -1.0
        self.wm.prt_progress_text = ""

    def tearDown(self):
        wm = self.bpy.context.window_manager       # reset() replaces the window manager
        wm.prt_progress = -1.0
        wm.prt_progress_text = ""

    def select(self, *objs, active=None):
        for o in self.scene.objects:
            o.select_set(o in objs)
        self.bpy.context.view_layer.objects.active = active if active is not None else (objs[0] if objs else None)

    def baked_grid(self, name="grid", order=3, mode='SHADOWED'):
        obj = grid(self.bpy, self.scene, name)
        nv = len(obj.data.vertices)
        T = sh.cosine_lobe(np.tile([0.0, 0.0, 1.0], (nv, 1)), order) / math.pi
        channels = 3 if mode == 'INTERREFLECTED' else 1
        self.vertex_store.write_transfer(obj.data, np.tile(T, (1, channels)), dict(
            order=order, mode=mode, samples=128, bounces=2 if channels == 3 else 0, channels=channels,
            rays=2_000_000, seconds=4.0))
        return obj

    def draw(self, cls, **ctx):
        """Draw one panel (the registered class) into a fake layout; returns the recorder."""
        self.assertTrue(cls.is_registered, cls.__name__)
        self.assertIs(getattr(self.bpy.types, cls.bl_idname), cls)
        fake, rec = panel_self(self.bpy, cls)
        cls.draw(fake, make_context(self.bpy, **ctx))
        return rec

    def draw_all(self, **ctx):
        """Every panel, the time key list's rows and the preferences: {class name: recorder}."""
        out = {cls.__name__: self.draw(cls, **ctx) for cls in self.panels.panel_classes}
        ul = self.panels.PRT_UL_time_keys
        settings = self.scene.prt
        for layout_type in ('DEFAULT', 'GRID'):
            for i, key in enumerate(settings.time_keys):
                rec = Recorder(self.bpy)
                ul.draw_item(SimpleNamespace(layout_type=layout_type), make_context(self.bpy, **ctx),
                             FakeLayout(rec), settings, key, 0, settings, "time_key_index", i)
                out.setdefault(f"PRT_UL_time_keys/{layout_type}", rec)
        prefs = self.preferences.get_preferences()
        rec = Recorder(self.bpy)
        type(prefs).draw(PreferencesSelf(prefs, FakeLayout(rec)), self.bpy.context)
        out["preferences"] = rec
        return out


# ----------------------------------------------------------------------------------------------------------------

class TestPanelsDraw(UICase):
    def assert_all_draw(self, **ctx):
        recs = self.draw_all(**ctx)
        for name, rec in recs.items():
            self.assertTrue(rec.calls, f"{name} drew nothing")
        return recs

    def test_nothing_baked_no_world(self):
        self.scene.world = None
        recs = self.assert_all_draw()
        lighting = recs["PRT_PT_lighting"]
        self.assertIn("no world", lighting.text().lower())
        self.assertIn("No lighting converted yet", lighting.labels())
        self.assertIn((self.scene, "world"), lighting.props())
        self.assertEqual([o for o, _ in lighting.operators()], ["prt.load_hdri", "prt.world_to_sh"])
        self.assertIn("No lighting converted yet", recs["PRT_PT_lighting_preview"].labels())
        self.assertIn("Select the mesh objects to bake", recs["PRT_PT_bake_objects"].labels())
        self.assertIn("The active object is not a mesh", recs["PRT_PT_bake_info"].labels())
        self.assertFalse(recs["PRT_PT_bake"].of("progress"))

    def test_converted_lighting_and_preview(self):
        constant_world(self.bpy, self.scene, 0.5)
        self.assertEqual(self.bpy.ops.prt.world_to_sh(order=4), {'FINISHED'})
        recs = self.assert_all_draw()
        text = recs["PRT_PT_lighting"].text()
        self.assertIn("Order 4 (16 coefficients) from color", text)
        self.assertIn("Constant color", text)
        preview = recs["PRT_PT_lighting_preview"].labels()
        c0 = 0.5 * math.sqrt(4 * math.pi)
        self.assertIn(f"Mean radiance  {0.5:.3f}  {0.5:.3f}  {0.5:.3f}", preview)
        self.assertEqual(preview.count(f"{c0:+.3f}"), 3, "the DC coefficient, R G B")
        self.assertIn("L1,-1", preview)
        self.assertIn("L2,+2", preview)
        self.assertNotIn("L3,0", preview, "only bands 0..2 are listed")
        self.assertIn("+ 7 coefficients of higher bands", preview)

    def test_hdri_world_summary(self):
        self.assertEqual(self.bpy.ops.prt.load_hdri(filepath=os.path.join(HDRI, "studio.exr"), order=2),
                         {'FINISHED'})
        text = self.assert_all_draw()["PRT_PT_lighting"].text()
        self.assertIn("Image 'studio.exr'", text)
        self.assertIn("Order 2 (4 coefficients) from studio.exr", text)

    def test_baked_selection(self):
        a = self.baked_grid("a")
        b = grid(self.bpy, self.scene, "b")
        empty = self.bpy.data.objects.new("empty", None)
        self.scene.collection.objects.link(empty)
        self.select(a, b, empty)
        recs = self.assert_all_draw()
        objects = recs["PRT_PT_bake_objects"].labels()
        self.assertEqual(objects[:4], ["a", "Shadowed, order 3", "b", "Not baked"])
        self.assertIn("1 selected object is not a mesh (ignored)", objects)
        info = recs["PRT_PT_bake_info"].labels()
        for expect in ("Shadowed", "3 (9 coefficients)", "128 rays per vertex", "4.00 s", "2,000,000", "0.50 M",
                       "16"):
            self.assertIn(expect, info)
        self.assertNotIn("Bounces", info)
        bake_ops = recs["PRT_PT_bake"].operators()
        self.assertEqual(bake_ops[0][0], "prt.bake_transfer")
        self.assertEqual(recs["PRT_PT_bake"].of("operator")[0].args["text"], "Bake 2 Objects")

    def test_interreflected_info_and_stale_mesh(self):
        ob = self.baked_grid("rgb", order=5, mode='INTERREFLECTED')
        ob.data.vertices.add(1)
        self.select(ob)
        info = self.draw(self.panels.PRT_PT_bake_info)
        text = info.text()
        self.assertIn("Bounces", info.labels())
        self.assertIn("5 (25 coefficients x RGB)", info.labels())
        self.assertIn("19 (relit: the material reads 1)", info.labels())
        self.assertIn("edited since the bake", text)
        self.assertEqual(self.draw(self.panels.PRT_PT_bake_objects).labels()[1], "Edited since the bake")

    def test_shared_mesh_flagged(self):
        a = self.baked_grid("a")
        b = self.bpy.data.objects.new("b", a.data)
        self.scene.collection.objects.link(b)
        self.select(a)
        self.assertEqual(self.draw(self.panels.PRT_PT_bake_objects).labels()[1], "Mesh shared: make single user")

    def test_many_objects_truncated(self):
        objs = [grid(self.bpy, self.scene, f"g{i}", size=2) for i in range(self.panels.MAX_LISTED_OBJECTS + 3)]
        self.select(*objs)
        labels = self.draw(self.panels.PRT_PT_bake_objects).labels()
        self.assertIn("... and 3 more", labels)
        self.assertEqual(labels.count("Not baked"), self.panels.MAX_LISTED_OBJECTS)

    def test_daytime_keys_present(self):
        s = self.scene.prt
        for name, frame in (("sunrise", 1), ("night", 11)):
            self.assertEqual(self.bpy.ops.prt.time_key_add(), {'FINISHED'})
            k = s.time_keys[-1]
            k.name, k.frame, k.filepath = name, frame, os.path.join(HDRI, f"{name}.exr")
        self.assertEqual(self.bpy.ops.prt.key_daytime(order=2), {'FINISHED'})
        missing = s.time_keys.add()
        missing.name, missing.frame, missing.filepath = "gone", 11, "/nonexistent/x.exr"
        s.time_key_index = 0
        recs = self.assert_all_draw()
        day = recs["PRT_PT_daytime"]
        tl = day.of("template_list")
        self.assertEqual(len(tl), 1)
        self.assertEqual((tl[0].args["listtype_name"], tl[0].args["propname"], tl[0].args["active_propname"]),
                         ("PRT_UL_time_keys", "time_keys", "time_key_index"))
        ops = day.operators()
        names = [o for o, _ in ops]
        for op in ("prt.time_key_add", "prt.time_key_remove", "prt.time_key_move", "prt.key_daytime",
                   "prt.keyframe_lighting", "prt.clear_lighting_keys"):
            self.assertIn(op, names)
        self.assertEqual([v["direction"] for o, v in ops if o == "prt.time_key_move"], ['UP', 'DOWN'])
        moves = [c for c in day.of("operator") if c.args["operator"] == "prt.time_key_move"]
        self.assertFalse(moves[0].layout.effective("enabled"), "the first key cannot move up")
        self.assertTrue(moves[1].layout.effective("enabled"))
        key = s.time_keys[0]
        for name in ("frame", "filepath", "strength", "rotation_z"):
            self.assertIn((key, name), day.props())
        self.assertIn((s, "interpolation"), day.props())
        self.assertEqual(dict(ops)["prt.keyframe_lighting"], {"interpolation": s.interpolation})
        self.assertIn("Lighting keyed at 2 frames (1 to 11)", day.labels())
        self.assertIn("Keyframed at 2 frames", recs["PRT_PT_lighting"].text())
        # the missing file and the shared frame are flagged on the selected key
        s.time_key_index = 2
        labels = self.draw(self.panels.PRT_PT_daytime).labels()
        self.assertIn("HDRI file not found", labels)
        self.assertIn("Another key is at frame 11", labels)
        # list rows: name, frame, file
        rec = Recorder(self.bpy)
        self.panels.PRT_UL_time_keys.draw_item(SimpleNamespace(layout_type='DEFAULT'), make_context(self.bpy),
                                               FakeLayout(rec), s, s.time_keys[2], 0, s, "time_key_index", 2)
        self.assertEqual(rec.props(), [(s.time_keys[2], "name")])
        self.assertEqual(rec.labels(), ["11", "x.exr"])
        self.assertEqual(rec.of("label")[1].args["icon"], 'ERROR')

    def test_no_time_keys(self):
        day = self.draw(self.panels.PRT_PT_daytime)
        self.assertFalse([p for p in day.props() if p[1] == "frame"], "no key, no key settings")
        self.assertIn("prt.key_daytime", [o for o, _ in day.operators()])
        self.assertFalse(self.bpy.ops.prt.key_daytime.poll())
        self.assertFalse(self.bpy.ops.prt.time_key_remove.poll())

    def test_viewport_hint(self):
        for shading, hint in (('SOLID', True), ('WIREFRAME', True), ('MATERIAL', False), ('RENDERED', False)):
            with self.subTest(shading=shading):
                rec = self.draw(self.panels.PRT_PT_shading, shading=shading)
                self.assertEqual("Use Material Preview or Rendered shading to see PRT" in rec.text(), hint)
                self.assertEqual([o for o, _ in rec.operators()],
                                 ["prt.setup_shading", "prt.remove_shading", "prt.apply_lighting",
                                  "prt.preview_lighting"])
        self.scene.render.engine = 'BLENDER_WORKBENCH'
        self.assertIn("Workbench", self.draw(self.panels.PRT_PT_shading, shading='RENDERED').text())
        self.draw(self.panels.PRT_PT_shading, space=False)          # no 3D view: no hint, no error


class TestBakePanel(UICase):
    def test_auto_order_note(self):
        world = self.bpy.data.worlds.new("grey")
        if self.bpy.app.version < (5, 0, 0):
            world.use_nodes = True
        self.scene.world = world
        self.assertEqual(self.bpy.ops.prt.world_to_sh(auto_order=True, error_budget=2.0), {'FINISHED'})
        text = self.draw(self.panels.PRT_PT_lighting).text()
        self.assertIn("Auto: order 1 for unshadowed light", text)
        self.assertIn("shadowed bakes choose up to order 8", text)

    def test_split_sun_note(self):
        lighting = harness.addon_module("bake.lighting.lighting")
        self.assertNotIn("split sun", self.draw(self.panels.PRT_PT_lighting).text())
        lighting.store(self.scene, np.ones((9, 3)), "test", "h", suns=[(np.array([0.0, 0.0, 1.0]), np.ones(3))])
        self.assertIn("1 split sun: each has its own baked shadow", self.draw(self.panels.PRT_PT_lighting).text())

    def test_automatic_settings_reach_the_operators(self):
        s = self.scene.prt
        s.auto_order, s.error_budget, s.split_sun = True, 3.5, True
        rec = self.draw(self.panels.PRT_PT_bake)
        op = dict(rec.operators())["prt.bake_transfer"]
        self.assertEqual((op["order"], op["error_budget"]), (0, 3.5), "order 0 = automatic")
        self.assertNotIn("bake_order", [n for d, n in rec.props() if d == s])
        self.assertIn("Order: automatic (budget 3.5%)", rec.text())
        lighting = self.draw(self.panels.PRT_PT_lighting)
        op = dict(lighting.operators())["prt.world_to_sh"]
        self.assertEqual((op["auto_order"], op["error_budget"], op["split_sun"]), (True, 3.5, True))

    def test_bake_button_carries_settings(self):
        s = self.scene.prt
        self.assertEqual((s.bake_mode, s.bake_order, s.bake_samples, s.bake_bounces), ('SHADOWED', 3, 256, 2))
        for mode, order, samples, bounces in (('SHADOWED', 3, 256, 2), ('INTERREFLECTED', 4, 64, 3),
                                              ('UNSHADOWED', 6, 32, 0)):
            with self.subTest(mode=mode):
                s.bake_mode, s.bake_order, s.bake_samples, s.bake_bounces = mode, order, samples, bounces
                s.bake_auto_bounces = False
                rec = self.draw(self.panels.PRT_PT_bake)
                ops = rec.operators()
                self.assertEqual(ops[0], ("prt.bake_transfer", dict(
                    mode=mode, order=order, error_budget=2.0, samples=samples, adaptive=True, auto_mode=False,
                    bounces=bounces, target='VERTICES', denoise=False, resolution=512, texel_density=0.0, uv_map="")))
                names = [n for d, n in rec.props() if d == s]
                self.assertEqual(names, ["bake_mode", "bake_target", "bake_order", "bake_auto_samples", "bake_samples",
                                         "bake_adaptive", "bake_denoise", "bake_auto_mode"]
                                 + (["bake_auto_bounces", "bake_bounces"] if mode == 'INTERREFLECTED' else []))
                self.assertEqual(rec.prop_call("bake_samples").layout.effective("active"), mode != 'UNSHADOWED')
                self.assertTrue(rec.of("operator")[0].layout.effective("enabled"))
        s.bake_mode, s.bake_auto_bounces = 'INTERREFLECTED', True        # Auto Bounces: -1, the budget shown
        rec = self.draw(self.panels.PRT_PT_bake)
        self.assertEqual(rec.operators()[0][1]["bounces"], -1)
        self.assertIn("Bounces: automatic (budget 2.0%)", rec.text())
        self.assertNotIn("bake_bounces", [n for d, n in rec.props() if d == s])
        s.bake_mode, s.bake_auto_samples, s.bake_denoise = 'SHADOWED', True, True      # Auto Samples: what it picks
        rec = self.draw(self.panels.PRT_PT_bake)
        self.assertEqual(rec.operators()[0][1]["samples"], 0)
        self.assertIn("Max Samples: 128 (automatic)", rec.text())
        self.assertNotIn("bake_samples", [n for d, n in rec.props() if d == s])

    def test_the_settings_bake(self):
        """The operator properties the panel sets run a real bake with those settings."""
        s = self.scene.prt
        s.bake_mode, s.bake_order, s.bake_samples = 'UNSHADOWED', 2, 16
        ob = grid(self.bpy, self.scene, "g", size=3)
        self.select(ob)
        _, props = self.draw(self.panels.PRT_PT_bake).operators()[0]
        self.assertEqual(self.bpy.ops.prt.bake_transfer(**props), {'FINISHED'})
        meta = self.vertex_store.read_meta(ob.data)
        self.assertEqual((meta["mode"], meta["order"]), ('UNSHADOWED', 2))
        self.assertIn("Unshadowed, order 2", self.draw(self.panels.PRT_PT_bake_objects).labels())

    def test_progress_only_while_baking(self):
        rec = self.draw(self.panels.PRT_PT_bake)
        self.assertFalse(rec.of("progress"))
        self.assertNotIn("Esc", rec.text())
        self.wm.prt_progress = 0.25
        self.wm.prt_progress_text = "grid: 100/400 vertices"
        ob = grid(self.bpy, self.scene)
        self.select(ob)
        self.assertEqual(len(self.draw_all()), len(self.panels.panel_classes) + 1, "every panel draws mid-bake")
        rec = self.draw(self.panels.PRT_PT_bake)
        bars = rec.of("progress")
        self.assertEqual(len(bars), 1)
        self.assertAlmostEqual(bars[0].args["factor"], 0.25, places=6)
        self.assertEqual(bars[0].args["type"], 'BAR')
        self.assertEqual(bars[0].args["text"], "grid: 100/400 vertices")
        self.assertIn("Esc", rec.text())
        bake_call = [c for c in rec.of("operator") if c.args["operator"] == "prt.bake_transfer"][0]
        self.assertFalse(bake_call.layout.effective("enabled"), "no second bake while one runs")
        self.assertFalse(rec.prop_call("bake_mode").layout.effective("enabled"))
        self.wm.prt_progress_text = ""
        self.wm.prt_progress = 0.0
        bars = self.draw(self.panels.PRT_PT_bake).of("progress")
        self.assertEqual(bars[0].args["text"], "Baking 0%")
        self.wm.prt_progress = -1.0
        self.assertFalse(self.draw(self.panels.PRT_PT_bake).of("progress"))

    def test_eevee_attribute_note(self):
        s = self.scene.prt
        VS = self.vertex_store
        for mode, order, over in (('SHADOWED', 6, False), ('SHADOWED', 7, True), ('UNSHADOWED', 8, True),
                                  ('INTERREFLECTED', 4, False), ('INTERREFLECTED', 5, True)):
            with self.subTest(mode=mode, order=order):
                s.bake_mode, s.bake_order = mode, order
                channels = 3 if mode == 'INTERREFLECTED' else 1
                count = VS.eevee_attribute_count(order, channels)
                text = self.draw(self.panels.PRT_PT_bake).text()
                self.assertEqual("relit on the CPU" in text, over, text)     # past 12 of Eevee's 14: relit
                if over:
                    self.assertIn(f"needs {count} attributes, more than the 12 of Eevee's 14", text)
                else:
                    self.assertIn(f"{count} of the 12 attributes a PRT material reads (Eevee: 14)", text)

    def test_operator_polls(self):
        ops = self.bpy.ops.prt
        self.select()
        self.assertFalse(ops.bake_transfer.poll())
        self.assertFalse(ops.setup_shading.poll())
        self.assertFalse(ops.apply_lighting.poll())
        self.assertFalse(ops.clear_transfer.poll())
        plain = grid(self.bpy, self.scene, "plain")
        self.select(plain)
        self.assertTrue(ops.bake_transfer.poll())
        self.assertFalse(ops.setup_shading.poll())
        baked = self.baked_grid("baked")
        self.select(baked)
        for name in ("bake_transfer", "setup_shading", "clear_transfer"):
            self.assertTrue(getattr(ops, name).poll(), name)
        self.assertFalse(ops.apply_lighting.poll(), "no lighting converted yet")
        self.assertFalse(ops.remove_shading.poll())
        self.assertFalse(ops.keyframe_lighting.poll())
        self.assertFalse(ops.clear_lighting_keys.poll())
        self.scene.world = None
        self.assertFalse(ops.world_to_sh.poll())
        harness.addon_module("bake.lighting.lighting").store(self.scene, np.ones((9, 3)), "test", "h")
        self.assertTrue(ops.apply_lighting.poll())
        self.assertTrue(ops.keyframe_lighting.poll())


class TestPropertiesAndOperators(UICase):
    def _undescribed(self, rna, skip_hidden=True):
        return [p.identifier for p in rna.properties
                if p.identifier != "rna_type" and not p.identifier.startswith("bl_")
                and not (skip_hidden and p.is_hidden) and not p.description.strip()]

    def test_scene_settings_described(self):
        s = self.scene.prt
        self.assertEqual(self._undescribed(s.bl_rna, skip_hidden=False), [])
        time_key = harness.addon_module("bake.state.props").PRT_TimeKey
        self.assertEqual(self._undescribed(time_key.bl_rna, skip_hidden=False), [])
        wm = self.bpy.types.WindowManager.bl_rna.properties
        for name in ("prt_progress", "prt_progress_text"):
            self.assertTrue(wm[name].description)
        prefs = self.preferences.get_preferences()
        self.assertEqual(self._undescribed(prefs.bl_rna, skip_hidden=False), [])
        for name in ("bake_order", "bake_samples", "bake_bounces", "order", "strength"):
            p = s.bl_rna.properties[name]
            self.assertLess(p.soft_max, 10_000, f"{name} needs a soft maximum")
        self.assertEqual(self.wm.prt_progress, -1.0)

    def test_operators_described(self):
        names = [n for n in dir(self.bpy.ops.prt) if not n.startswith("_")]
        self.assertGreaterEqual(len(names), 13)
        missing = []
        for name in names:
            rna = getattr(self.bpy.ops.prt, name).get_rna_type()
            if not rna.description.strip():
                missing.append(f"prt.{name}")
            missing += [f"prt.{name}.{p}" for p in self._undescribed(rna)
                        if (f"prt.{name}", p) not in KNOWN_MISSING_DESCRIPTIONS]
        self.assertEqual(missing, [])

    def test_every_panel_operator_exists(self):
        """Across the states, every operator drawn resolves (the fake checks get_rna_type) and all are covered."""
        drawn = set()
        for rec in self.draw_all().values():
            drawn.update(o for o, _ in rec.operators())
        ob = self.baked_grid()
        self.select(ob)
        for rec in self.draw_all().values():
            drawn.update(o for o, _ in rec.operators())
        expected = {"prt.world_to_sh", "prt.load_hdri", "prt.bake_transfer", "prt.clear_transfer",
                    "prt.setup_shading", "prt.remove_shading", "prt.apply_lighting", "prt.preview_lighting",
                    "prt.time_key_add",
                    "prt.time_key_remove", "prt.time_key_move", "prt.key_daytime", "prt.keyframe_lighting",
                    "prt.clear_lighting_keys"}
        self.assertEqual(drawn - {"prt.bake_cancel"}, expected)

    def test_fake_layout_rejects_mistakes(self):
        """The checks the draw tests rely on."""
        rec = Recorder(self.bpy)
        lay = FakeLayout(rec)
        with self.assertRaises(AssertionError):
            lay.prop(self.scene.prt, "no_such_property")
        with self.assertRaises(AssertionError):
            lay.operator("prt.no_such_operator")
        with self.assertRaises(AssertionError):
            lay.label(text="x", icon='NO_SUCH_ICON')
        with self.assertRaises(AssertionError):
            lay.row(no_such_arg=True)
        with self.assertRaises(AssertionError):
            lay.operator("prt.time_key_move").direction = 'SIDEWAYS'
        with self.assertRaises(AssertionError):
            lay.not_a_method()
        with self.assertRaises(AssertionError):
            lay.use_property_splitt = True
        row = lay.row()
        row.enabled = False
        self.assertFalse(row.column().effective("enabled"))


class TestPreferences(UICase):
    def test_category_reregisters_panels(self):
        prefs = self.preferences.get_preferences()
        self.assertIsNotNone(prefs)
        self.assertEqual(prefs.category, "PRT")
        try:
            prefs.category = "Bakery"
            for cls in self.panels.panel_classes:
                with self.subTest(panel=cls.__name__):
                    self.assertTrue(cls.is_registered)
                    registered = getattr(self.bpy.types, cls.bl_idname)
                    self.assertIs(registered, cls)
                    self.assertEqual(registered.bl_category, "Bakery")
            self.draw(self.panels.PRT_PT_bake_info)        # children still find their parent
            prefs.category = "   "
            self.assertEqual(self.panels.PRT_PT_bake.bl_category, "PRT", "blank falls back to PRT")
        finally:
            prefs.category = "PRT"
        self.assertTrue(all(c.bl_category == "PRT" and c.is_registered for c in self.panels.panel_classes))

    def test_preferences_seed_scene_settings(self):
        prefs = self.preferences.get_preferences()
        try:
            prefs.default_order, prefs.default_samples = 5, 64
            scene = harness.reset(automatic=True)        # load_post seeds the new file's scene (unpinned)
            s = scene.prt
            self.assertEqual((s.order, s.bake_order, s.bake_samples), (5, 5, 64))
            s.bake_order, s.bake_samples = 2, 1024       # the user's values are kept
            s.order = 3                                   # even when equal to the built-in default
            prefs.default_order, prefs.default_samples = 6, 8
            self.assertEqual(self.preferences.apply_preferences(scene), [])
            self.assertEqual((s.order, s.bake_order, s.bake_samples), (3, 2, 1024))
            other = self.bpy.data.scenes.new("other")
            self.assertEqual(sorted(self.preferences.apply_preferences(other)),
                             ["bake_order", "bake_samples", "order"])
            self.assertEqual((other.prt.order, other.prt.bake_order, other.prt.bake_samples), (6, 6, 8))
        finally:
            prefs.default_order, prefs.default_samples = 3, 256
        scene = harness.reset()
        self.assertEqual((scene.prt.order, scene.prt.bake_order, scene.prt.bake_samples), (3, 3, 256))

    def test_preferences_draw(self):
        rec = self.draw_all()["preferences"]
        self.assertEqual([n for _, n in rec.props()], ["category", "default_order", "default_samples"])


if __name__ == "__main__":
    unittest.main()
