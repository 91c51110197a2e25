"""Robustness matrix: a table of hostile scenes and inputs x every ``bpy.ops.prt.*`` operator, run with subTest.

For every (case, operator) pair the scene is rebuilt from scratch, the operator's prerequisites are run (a bake
before Apply Lighting, time keys before Key All, ...), a snapshot of every mesh, material, world, node group and the
scene's PRT storage is taken, the operator runs and:
- the process survives and no Python traceback is printed;
- the outcome is the expected one: FINISHED (optionally with a warning containing a fragment), CANCELLED with an
  error containing a fragment, or poll() False with a poll message containing a fragment;
- on refusal (CANCELLED or poll False) the snapshot is byte-for-byte unchanged;
- on success the written data is finite (transfer, lighting attributes, the SH lighting and its node group), a
  bake's values are plausible against the unshadowed transfer every vertex has (`_plausible_transfer`), and
  Remove Shading restores the materials exactly as they were before Set Up Shading.

The bugs this table found have regression tests of their own in ``test_robustness_bugs.py``.
"""

import math
import os
import unittest

import numpy as np

import harness
import test_robustness_support as R

# ----------------------------------------------------------------------------------------------------------------
# Operators: key -> (bpy.ops.prt name, default kwargs, prerequisite)

OPS = {
    "world_to_sh": ("world_to_sh", dict(order=3, force=True), None),
    "load_hdri": ("load_hdri", dict(order=3), None),
    "bake_unshadowed": ("bake_transfer", dict(mode='UNSHADOWED', order=3), None),
    "bake_shadowed": ("bake_transfer", dict(mode='SHADOWED', order=3, samples=4), None),
    "bake_interreflected": ("bake_transfer", dict(mode='INTERREFLECTED', order=2, samples=4, bounces=1), None),
    "apply_lighting": ("apply_lighting", {}, "bake"),
    "clear_transfer": ("clear_transfer", {}, "bake"),
    "setup_shading": ("setup_shading", {}, "bake"),
    "remove_shading": ("remove_shading", {}, "shade"),
    "keyframe_lighting": ("keyframe_lighting", dict(frame=1), None),
    "clear_lighting_keys": ("clear_lighting_keys", {}, "keyframe"),
    "key_daytime": ("key_daytime", dict(order=2), "keys"),
    "time_key_add": ("time_key_add", {}, None),
    "time_key_remove": ("time_key_remove", {}, "keys"),
    "time_key_move": ("time_key_move", dict(direction='DOWN'), "keys"),
    "bake_cancel": ("bake_cancel", {}, None),
}
BAKES = ("bake_unshadowed", "bake_shadowed", "bake_interreflected")
MESH_OPS = BAKES + ("apply_lighting", "clear_transfer", "setup_shading", "remove_shading")
BAKED_OPS = ("apply_lighting", "clear_transfer", "setup_shading", "remove_shading")
DEFAULT = {"bake_cancel": ("poll", "No bake is running")}

OK = "ok"


def warn(fragment):
    return ("warn", fragment)


def error(fragment):
    return ("error", fragment)


def poll(fragment):
    return ("poll", fragment)


def _expand(spec):
    out = {}
    for key, value in spec.items():
        keys = {"BAKES": BAKES, "MESH_OPS": MESH_OPS, "BAKED_OPS": BAKED_OPS}.get(key, (key,))
        for k in keys:
            out[k] = value
    return out


# ----------------------------------------------------------------------------------------------------------------
# Files (written once per process)

_FILES = {}


def hdri(kind):
    """Path of a small test HDRI: 'good', 'nan', 'inf', 'negative', 'big5', 'big30', 'tiny', 'notimage'."""
    if kind in _FILES:
        return _FILES[kind]
    path = harness.tmp_path(f"robust_{kind}.exr")
    if kind == "notimage":
        with open(path, "wb") as f:
            f.write(b"this is not an EXR file\n" * 4)
    elif kind == "tiny":
        R.write_hdri(path, np.ones((1, 1, 3), np.float32))
    else:
        R.write_hdri(path, PIXELS[kind]())
    _FILES[kind] = path
    return path


def _poke(value, where=(slice(3, 5), slice(6, 9))):
    return lambda: R.sky_pixels(value=lambda px: px.__setitem__(where, value))


def _negative():
    px = R.sky_pixels()
    px[:8, :8] = -2.0
    return px


PIXELS = {"good": R.sky_pixels, "nan": _poke(np.nan), "inf": _poke(np.inf), "negative": _negative,
          "big5": _poke(1e5), "big30": _poke(1e30)}


# ----------------------------------------------------------------------------------------------------------------
# Scene building blocks

def W():
    return harness.addon_module("bake.lighting.world")


def std_world(kind="good", convert=True):
    """A world with an Environment Texture of the test HDRI (an in-memory image), converted at order 3."""
    img = R.float_image(f"sky_{kind}", PIXELS[kind]())
    R.image_world(img)
    if convert:
        _quiet(lambda: W().convert_and_store(R.bpy().context.scene, 3, force=True))


def _quiet(fn):
    out = []
    with R.captured_output(out):
        return fn()


def receivers(*objs):
    R.select_only(list(objs))
    return objs


def scene_std(env=None):
    """A sphere over a ground grid, both selected, the standard world converted."""
    std_world()
    ground = R.grid_object("Ground", cuts=4, size=4.0, location=(0, 0, -1.0))
    sphere = R.ico("Sphere")
    receivers(sphere, ground)


def _sphere_only(env):
    """The standard scene with only the sphere selected."""
    scene_std()
    receivers(R.bpy().data.objects["Sphere"])


def build(*steps):
    def fn(env):
        for s in steps:
            s(env)
    return fn


# Geometry cases --------------------------------------------------------------------------------------------------

def _nothing_selected(env):
    scene_std()
    R.select_only([])


def _non_mesh(env):
    b = R.bpy()
    std_world()
    R.ico("Sphere")
    empty = R.link(b.data.objects.new("Empty", None))
    cam = R.link(b.data.objects.new("Camera", b.data.cameras.new("Camera")))
    lamp = R.link(b.data.objects.new("Lamp", b.data.lights.new("Lamp", 'POINT')))
    curve = b.data.curves.new("Curve", 'CURVE')
    curve.splines.new('BEZIER')
    crv = R.link(b.data.objects.new("Curve", curve))
    receivers(empty, cam, lamp, crv)


def _mixed(env):
    b = R.bpy()
    std_world()
    empty = R.link(b.data.objects.new("Empty", None))
    receivers(empty, R.ico("Sphere"))


def _empty_scene(env):
    std_world()


def _no_vertices(env):
    std_world()
    receivers(R.mesh_object("Void", []), R.ico("Sphere"))


def _no_faces(env):
    std_world()
    receivers(R.mesh_object("Wire", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], edges=[(0, 1), (1, 2), (2, 3)]))


def _loose(env):
    std_world()
    ob = R.grid_object("Grid")
    me = ob.data
    n = len(me.vertices)
    me.vertices.add(3)
    me.vertices[n].co = (3, 0, 0)
    me.vertices[n + 1].co = (3, 1, 0)
    me.vertices[n + 2].co = (0, 0, 2)
    me.edges.add(1)
    me.edges[-1].vertices = (n, n + 1)
    me.update()
    receivers(ob)


def _degenerate(env):
    std_world()
    verts = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (2, 2, 2), (2, 2, 2), (2, 2, 2), (3, 0, 0), (4, 0, 0), (5, 0, 0),
             (0, 0, 1e-9), (1, 0, 1e-9), (0.5, 1e-12, 1e-9)]
    receivers(R.mesh_object("Degenerate", verts, faces=[(0, 1, 2), (3, 4, 5), (6, 7, 8), (9, 10, 11)]))


def _ngon_nonmanifold(env):
    std_world()
    ring = [(math.cos(a), math.sin(a), 0.0) for a in np.linspace(0, 2 * math.pi, 9)[:-1]]
    ngon = R.mesh_object("Ngon", ring, faces=[tuple(range(8))])
    # Three quads sharing one edge (a fin), and a bow tie (two triangles sharing one vertex).
    verts = [(0, 0, 0), (0, 0, 1), (1, 0, 0), (1, 0, 1), (-1, 0, 0), (-1, 0, 1), (0, 1, 0), (0, 1, 1),
             (2, 2, 0), (3, 2, 0), (2.5, 3, 0), (2, 4, 0), (3, 4, 0)]
    fin = R.mesh_object("Fin", verts, faces=[(0, 2, 3, 1), (0, 1, 5, 4), (0, 6, 7, 1), (8, 9, 10), (10, 11, 12)],
                        location=(0, 0, 2))
    receivers(ngon, fin)


def _flipped(env):
    import bmesh
    std_world()
    ground = R.grid_object("Ground", cuts=4, size=4.0, location=(0, 0, -1.0))
    sphere = R.ico("Sphere")
    for ob in (ground, sphere):
        bm = bmesh.new()
        bm.from_mesh(ob.data)
        bmesh.ops.reverse_faces(bm, faces=bm.faces[:])
        bm.to_mesh(ob.data)
        bm.free()
    receivers(sphere, ground)


def _zero_normals(env):
    std_world()
    # Two coincident faces of opposite winding: their vertex normals cancel.
    receivers(R.mesh_object("Sheet", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], faces=[(0, 1, 2), (0, 2, 1)]),
              R.ico("Sphere", location=(0, 0, 2)))


def _scale(scale):
    def fn(env):
        scene_std()
        for ob in R.bpy().context.selected_objects:
            ob.scale = scale
    return fn


def _parent_constraints(env):
    b = R.bpy()
    scene_std()
    parent = R.link(b.data.objects.new("Parent", None))
    parent.rotation_euler = (0.3, 0.2, 1.0)
    parent.scale = (2.0, 0.5, 1.0)
    target = R.link(b.data.objects.new("Target", None))
    target.location = (3, 1, 2)
    sphere, ground = b.data.objects["Sphere"], b.data.objects["Ground"]
    sphere.parent = parent
    c = sphere.constraints.new('TRACK_TO')
    c.target = target
    c2 = ground.constraints.new('COPY_ROTATION')
    c2.target = parent
    receivers(sphere, ground)


def _scene_scale(s):
    def fn(env):
        std_world()
        ground = R.grid_object("Ground", cuts=4, size=4.0 * s, location=(0, 0, -1.0 * s))
        sphere = R.ico("Sphere", radius=s)
        receivers(sphere, ground)
    return fn


def _instanced(with_mesh):
    def fn(env):
        b = R.bpy()
        std_world()
        coll = b.data.collections.new("Props")
        coll.objects.link(b.data.objects.new("Prop", R.ico("PropSrc").data))
        b.context.scene.collection.objects.unlink(b.data.objects["PropSrc"])
        b.data.objects.remove(b.data.objects["PropSrc"])
        inst = R.link(b.data.objects.new("Instance", None))
        inst.instance_type = 'COLLECTION'
        inst.instance_collection = coll
        inst.location = (0, 0, 2)
        if with_mesh:
            receivers(inst, R.grid_object("Ground", size=4.0))
        else:
            receivers(inst)
    return fn


def _linked_duplicates(both):
    def fn(env):
        b = R.bpy()
        std_world()
        a = R.ico("A")
        twin = R.link(b.data.objects.new("B", a.data))
        twin.location = (3, 0, 0)
        receivers(a, twin) if both else receivers(a)
    return fn


def _hidden(how):
    def fn(env):
        scene_std()
        sphere = R.bpy().data.objects["Sphere"]
        if how == "hide_set":
            sphere.hide_set(True)
            R.bpy().data.objects["Ground"].hide_set(True)
        elif how == "hide_viewport":
            sphere.hide_viewport = True
            R.bpy().data.objects["Ground"].hide_viewport = True
        elif how == "hide_render":
            sphere.hide_render = True
        elif how == "occluder":
            sphere.hide_set(True)
            receivers(R.bpy().data.objects["Ground"])
    return fn


def _library(with_local):
    def fn(env):
        std_world()
        ob = R.link_library("objects")
        R.link(ob)
        if with_local:
            receivers(ob, R.ico("Local", location=(3, 0, 0)))
        else:
            receivers(ob)
    return fn


def _library_instance(env):
    b = R.bpy()
    std_world()
    coll = R.link_library("collections")
    inst = R.link(b.data.objects.new("LibInstance", None))
    inst.instance_type = 'COLLECTION'
    inst.instance_collection = coll
    receivers(inst)


def _subdivision(env):
    scene_std()
    R.bpy().data.objects["Sphere"].modifiers.new("Subdivision", 'SUBSURF')


def _deform_only(env):
    scene_std()
    sphere = R.bpy().data.objects["Sphere"]
    m = sphere.modifiers.new("Twist", 'SIMPLE_DEFORM')
    m.angle = 0.7
    d = sphere.modifiers.new("Displace", 'DISPLACE')
    d.strength = 0.3
    R.bpy().data.objects["Ground"].modifiers.new("Bend", 'SIMPLE_DEFORM').deform_method = 'BEND'


def _edit_after_bake(how):
    def fn(env):
        import bmesh
        me = R.bpy().data.objects["Sphere"].data
        if how == "add":
            me.vertices.add(2)
        else:
            bm = bmesh.new()
            bm.from_mesh(me)
            bm.verts.ensure_lookup_table()
            bmesh.ops.delete(bm, geom=[bm.verts[0]], context='VERTS')
            bm.to_mesh(me)
            bm.free()
        me.update()
    return fn


def _drop_transfer_attribute(env):
    me = R.bpy().data.objects["Sphere"].data
    if me.attributes.get("prt_t1") is not None:
        me.attributes.remove(me.attributes["prt_t1"])


def _odd_materials(env):
    b = R.bpy()
    std_world()
    sphere = R.ico("Sphere")
    other = R.ico("Other", location=(4, 0, 0))
    shared = R.principled("Shared", (0.2, 0.6, 0.2))
    other.data.materials.append(shared)
    me = sphere.data
    me.materials.append(None)                       # an empty slot
    me.materials.append(shared)                     # shared with an unselected object
    bare = b.data.materials.new("NoNodes")          # no output node at all
    if b.app.version < (5, 0, 0):
        bare.use_nodes = True
    bare.node_tree.nodes.clear()
    me.materials.append(bare)
    me.materials.append(R.principled("DataMat"))
    sphere.material_slots[3].link = 'OBJECT'        # an object-linked slot
    sphere.material_slots[3].material = R.principled("ObjectMat", (0.1, 0.1, 0.9))
    for i, p in enumerate(me.polygons):
        p.material_index = i % 4
    receivers(sphere)


def _order_mismatch(env):
    scene_std()
    _quiet(lambda: W().convert_and_store(R.bpy().context.scene, 2, force=True))


# World cases -----------------------------------------------------------------------------------------------------

def _prior_lighting():
    """The user's earlier, good lighting (converted from the standard world): refusals must keep it."""
    std_world()
    R.bpy().context.scene.world.name = "Earlier World"


def _world_kind(kind):
    def fn(env):
        _prior_lighting()
        std_world(kind, convert=False)
        R.bpy().context.scene.world.name = f"World {kind}"
        receivers(R.ico("Sphere"))
        env["hdri"] = hdri(kind)
    return fn


def _world_missing_file(env):
    b = R.bpy()
    _prior_lighting()
    path = harness.tmp_path("robust_deleted.exr")
    R.write_hdri(path, R.sky_pixels())
    img = b.data.images.load(path)
    R.image_world(img)
    os.remove(path)
    receivers(R.ico("Sphere"))
    env["hdri"] = path


def _world_packed(env):
    b = R.bpy()
    _prior_lighting()
    path = harness.tmp_path("robust_packed.exr")
    R.write_hdri(path, R.sky_pixels())
    img = b.data.images.load(path)
    img.pack()
    R.image_world(img)
    os.remove(path)
    receivers(R.ico("Sphere"))


def _world_notimage(env):
    std_world()
    receivers(R.ico("Sphere"))
    env["hdri"] = hdri("notimage")


def _world_tiny(env):
    _prior_lighting()
    R.image_world(R.float_image("tiny", np.ones((1, 1, 3), np.float32)))
    receivers(R.ico("Sphere"))
    env["hdri"] = hdri("tiny")


def _world_empty_tree(env):
    _prior_lighting()
    w = R.new_world("Empty Tree")
    w.node_tree.nodes.clear()
    R.bpy().context.scene.world = w
    receivers(R.ico("Sphere"))


def _world_none(env):
    _prior_lighting()
    R.bpy().context.scene.world = None
    receivers(R.ico("Sphere"))


def _world_no_nodes(env):
    b = R.bpy()
    _prior_lighting()
    w = b.data.worlds.new("Plain")
    w.color = (0.3, 0.4, 0.5)
    if b.app.version < (5, 0, 0):
        w.use_nodes = False
    else:
        # 5.0 worlds always use nodes: the closest is an output fed by nothing (Cycles renders black).
        w.node_tree.nodes.remove(w.node_tree.nodes["Background"])
    b.context.scene.world = w
    receivers(R.ico("Sphere"))


def _world_env_without_image(env):
    _prior_lighting()
    w = R.image_world(None)
    w.name = "No Image"
    receivers(R.ico("Sphere"))


def _world_not_converted(env):
    std_world(convert=False)
    receivers(R.ico("Sphere"))


# Daytime cases ---------------------------------------------------------------------------------------------------

def _keys(*specs):
    """Time keys (name, frame, hdri kind or path); the 'keys' prerequisite then adds nothing."""
    def fn(env):
        scene_std()
        s = R.bpy().context.scene.prt
        for name, frame, kind in specs:
            k = s.time_keys.add()
            k.name, k.frame = name, frame
            k.filepath = hdri(kind) if kind in PIXELS or kind in ("tiny", "notimage") else kind
    return fn


def _key_index(index):
    def fn(env):
        s = R.bpy().context.scene.prt
        s.time_key_index = index
    return fn


# ----------------------------------------------------------------------------------------------------------------
# The table: name -> (build, expectations, options)

NOT_SELECTED = {"BAKES": poll("Nothing is selected"), "apply_lighting": poll("Nothing is selected"),
                "clear_transfer": poll("Nothing is selected"), "setup_shading": poll("Select the baked"),
                "remove_shading": poll("No selected object has PRT shading")}
NO_MESH = {"BAKES": poll("No mesh object"), "apply_lighting": poll("No mesh object"),
           "clear_transfer": poll("No mesh object"), "setup_shading": poll("Select the baked"),
           "remove_shading": poll("No selected object has PRT shading")}
NOT_BAKED = {"apply_lighting": poll("No selected object has a PRT bake"),
             "clear_transfer": poll("No selected object has a PRT bake"),
             "setup_shading": poll("No selected object is baked"),
             "remove_shading": poll("No selected object has PRT shading")}
NO_NORMAL = {"BAKES": warn("no normal")}


def refused_bake(fragment):
    return dict(NOT_BAKED, BAKES=error(fragment))


def world_refused(fragment, load=None, keys=None):
    return {"world_to_sh": error(fragment), "load_hdri": error(load or fragment),
            "key_daytime": error(keys or load or fragment)}


def world_warned(fragment):
    return {"world_to_sh": warn(fragment), "load_hdri": warn(fragment), "key_daytime": warn(fragment)}


NO_LIGHTING = {"apply_lighting": poll("no SH lighting"), "keyframe_lighting": poll("no SH lighting"),
               "setup_shading": warn("no SH lighting yet"), "clear_lighting_keys": poll("no keyframes")}

CASES = {
    # selection
    "nothing selected": (_nothing_selected, NOT_SELECTED),
    "only non-mesh objects selected": (_non_mesh, NO_MESH),
    "mesh and non-mesh objects selected": (_mixed, {}),
    "empty scene": (_empty_scene, NOT_SELECTED),
    # geometry
    "mesh without vertices": (_no_vertices, {}),
    "mesh without faces": (_no_faces, NO_NORMAL),
    "loose vertices and edges": (_loose, NO_NORMAL),
    "zero-area and degenerate triangles": (_degenerate, NO_NORMAL),
    "n-gons and non-manifold geometry": (_ngon_nonmanifold, {}),
    "flipped normals": (_flipped, {}),
    "zero normals": (_zero_normals, NO_NORMAL),
    "negative object scale": (_scale((-1.0, 1.0, 1.0)), {}),
    "negative non-uniform scale": (_scale((-0.5, 3.0, -2.0)), {}),
    "non-uniform object scale": (_scale((1.0, 5.0, 0.2)), {}),
    "zero object scale": (_scale((1.0, 1.0, 0.0)), NO_NORMAL),
    "parenting and constraints": (_parent_constraints, {}),
    "scene at 1e-4 scale": (_scene_scale(1e-4), {}),
    "scene at 1e4 scale": (_scene_scale(1e4), {}),
    "instanced collection selected": (_instanced(False), NO_MESH),
    "instanced collection and a mesh": (_instanced(True), {}),
    "linked duplicates both selected": (_linked_duplicates(True), refused_bake("shares its mesh")),
    "linked duplicate, one selected": (_linked_duplicates(False), refused_bake("shares its mesh")),
    "selected objects hidden (hide_set)": (_hidden("hide_set"), NOT_SELECTED),
    "objects disabled in viewports": (_hidden("hide_viewport"), NOT_SELECTED),
    "object hidden in render": (_hidden("hide_render"), {}),
    "hidden occluder": (_hidden("occluder"), {}),
    "linked library object": (_library(False), refused_bake("linked from a library")),
    "linked library object and a local mesh": (_library(True), refused_bake("linked from a library")),
    "library collection instance": (_library_instance, NO_MESH),
    "subdivision modifier": (_subdivision, {}),
    "deform-only modifiers": (_deform_only, {}),
    "vertices added after baking": (_sphere_only, {"apply_lighting": error("edited"),
                                                "setup_shading": error("edited")},
                                    dict(after_prep=_edit_after_bake("add"))),
    "vertex deleted after baking": (_sphere_only, {"apply_lighting": error("edited"), "setup_shading": error("edited")},
                                    dict(after_prep=_edit_after_bake("delete"))),
    "transfer attribute deleted after baking": (_sphere_only, {"apply_lighting": error("missing"),
                                                            "setup_shading": error("missing")},
                                                dict(after_prep=_drop_transfer_attribute)),
    "odd material slots": (_odd_materials, {}),
    "lighting order differs from the bake": (_order_mismatch, {"apply_lighting": warn("common bands")}),
    # worlds and HDRIs
    "HDRI with NaN": (_world_kind("nan"), world_warned("non-finite")),
    "HDRI with Inf": (_world_kind("inf"), world_warned("non-finite")),
    "HDRI with negative values": (_world_kind("negative"), world_warned("negative")),
    "HDRI with 1e5 values": (_world_kind("big5"), {}),
    "HDRI with 1e30 values": (_world_kind("big30"), {}),
    "missing image file": (_world_missing_file, world_refused("missing", load="not found")),
    "packed image, file deleted": (_world_packed, {}),
    "file that is not an image": (_world_notimage, {"load_hdri": error("Cannot read|could not be loaded"),
                                                    "key_daytime": error("cannot read|could not be loaded")}),
    "1x1 image": (_world_tiny, world_refused("too small")),
    "world with an empty node tree": (_world_empty_tree, {"world_to_sh": error("no World Output")}),
    "no world": (_world_none, {"world_to_sh": poll("no world")}),
    "world without nodes": (_world_no_nodes, {}),
    "environment texture without image": (_world_env_without_image, {"world_to_sh": error("has no image")}),
    "world never converted": (_world_not_converted, NO_LIGHTING),
    # parameters at and beyond the limits (bpy.ops clamps properties to their min/max)
    # order 0: world_to_sh uses the scene's order setting (3); bake_transfer clamps to 1 or picks an automatic order
    "order 0": (scene_std, {}, dict(kw=dict(order=0), check=lambda t, k, o: t.check_order(k, o, 3, "auto"))),
    "order 1": (scene_std, {}, dict(kw=dict(order=1), check=lambda t, k, o: t.check_order(k, o, 1, 1))),
    "order 16 (max)": (scene_std, {"BAKES": warn("Eevee")},
                       dict(kw=dict(order=16), check=lambda t, k, o: t.check_order(k, o, 16, 16))),
    "order 17 (max + 1)": (scene_std, dict(world_refused("out of range"), BAKES=warn("Eevee")),
                           dict(kw=dict(order=17), check=lambda t, k, o: t.check_order(k, o, None, 16))),
    "order 65 (beyond the property)": (scene_std, dict(world_refused("out of range"), BAKES=warn("Eevee")),
                                       dict(kw=dict(order=65), check=lambda t, k, o: t.check_order(k, o, None, 16))),
    "samples 1": (scene_std, {}, dict(kw=dict(samples=1), check=lambda t, k, o: t.check_meta(k, "samples", 1))),
    # samples 0: the automatic count (256 for the suite's bakes without Denoise)
    "samples 0": (scene_std, {}, dict(kw=dict(samples=0), check=lambda t, k, o: t.check_meta(k, "samples", 256))),
    # bounces below -1 clamp to -1: Auto Bounces (the count it chose is in the metadata)
    "negative bounces": (scene_std, {}, dict(kw=dict(bounces=-3),
                                             check=lambda t, k, o: t.check_meta(k, "auto_bounces", 1)
                                             if "interreflected" in k else t.check_meta(k, "bounces", 0))),
    # daytime keys
    "time keys sharing a frame": (_keys(("a", 5, "good"), ("b", 5, "good")), {"key_daytime": error("share frame")}),
    "time key without a file": (_keys(("a", 1, "good"), ("b", 9, "")), {"key_daytime": error("not found")}),
    "time key with a missing file": (_keys(("a", 1, "/nonexistent/prt/sky.exr"), ("b", 9, "good")),
                                     {"key_daytime": error("not found")}),
    "time key with NaN HDRI": (_keys(("a", 1, "nan"), ("b", 9, "good")), {"key_daytime": warn("non-finite")}),
    "time key index out of range": (_keys(("a", 1, "good"), ("b", 9, "good")),
                                    {"time_key_remove": poll("No time key selected"),
                                     "time_key_move": poll("No time key selected")},
                                    dict(after_prep=_key_index(7))),
    "last time key moved down": (_keys(("a", 1, "good"), ("b", 9, "good")), {"time_key_move": error("already the last")},
                                 dict(after_prep=_key_index(1))),
    "single time key": (_keys(("a", 1, "good")), {"time_key_move": poll("at least two")}),
}


class TestRobustnessMatrix(unittest.TestCase):
    """Every hostile case x every operator (see the module docstring)."""

    subtests = 0

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.transfer = harness.addon_module("bake.transfer.engine")
        cls.vertex_store = harness.addon_module("bake.store.vertex_store")
        cls.lighting = harness.addon_module("bake.lighting.lighting")
        cls.nodes = harness.addon_module("bake.lighting.nodes")
        cls.shading = harness.addon_module("bake.shading.material")
        cls.daytime = harness.addon_module("bake.lighting.daytime")
        cls.ops_bake = harness.addon_module("operators.bake")

    def tearDown(self):
        job = self.ops_bake.BakeJob.current
        if job is not None:
            job.cancel(self.bpy.context)

    # prerequisites -----------------------------------------------------------------------------------------------

    def _prep(self, prep, env):
        def quiet(name, **kw):
            try:
                _quiet(lambda: getattr(self.bpy.ops.prt, name)(**kw))
            except RuntimeError:
                pass        # the prerequisite itself may be refused in a hostile scene: the operator must cope
        if prep in ("bake", "shade"):
            if self.bpy.ops.prt.bake_transfer.poll():
                quiet("bake_transfer", mode='UNSHADOWED', order=3)
            if prep == "shade" and self.bpy.ops.prt.setup_shading.poll():
                env["before_shading"] = R.snapshot()
                quiet("setup_shading")
        elif prep == "keyframe":
            if self.bpy.ops.prt.keyframe_lighting.poll():
                quiet("keyframe_lighting", frame=1)
        elif prep == "keys":
            s = self.bpy.context.scene.prt
            if not len(s.time_keys):
                for frame, name in ((1, "good"), (11, env.get("hdri_key", env.get("hdri", hdri("good"))))):
                    k = s.time_keys.add()
                    k.name, k.frame = f"key {frame}", frame
                    k.filepath = name if os.path.isabs(str(name)) else hdri(name)

    # checks ------------------------------------------------------------------------------------------------------

    def check_order(self, key, outcome, world_order, bake_order):
        if outcome.status != 'FINISHED':
            return
        if key in ("world_to_sh", "load_hdri") and world_order is not None:
            self.assertEqual(self.lighting.lighting_order(self.bpy.context.scene), world_order)
        if key in BAKES:
            for ob in self.bpy.context.selected_objects:
                meta = self.vertex_store.read_meta(ob.data)
                if bake_order == "auto":
                    self.assertTrue(1 <= meta["order"] <= self.transfer.MAX_ORDER, meta)
                else:
                    self.assertEqual(meta["order"], bake_order)

    def check_meta(self, key, field, value):
        if key not in ("bake_shadowed", "bake_interreflected"):
            return
        for ob in self.bpy.context.selected_objects:
            meta = self.vertex_store.read_meta(ob.data)
            if field == "bounces" and key != "bake_interreflected":
                continue
            self.assertEqual(meta[field], value)

    def _finite_everything(self, key, outcome=None):
        scene = self.bpy.context.scene
        for me in self.bpy.data.meshes:
            for a in me.attributes:
                if a.name.startswith("prt_") and a.data_type == 'FLOAT_COLOR':
                    buf = np.empty(len(a.data) * 4, np.float32)
                    a.data.foreach_get("color", buf)
                    self.assertTrue(np.isfinite(buf).all(), f"{me.name}.{a.name} is not finite")
            meta = self.vertex_store.read_meta(me)
            if meta is not None and key in BAKES:
                self.assertEqual(meta["vertex_count"], len(me.vertices))
                no_normal = outcome is not None and any("no normal" in w for w in outcome.warnings)
                self._plausible_transfer(key, me, zeros_said=no_normal)
        lit = self.lighting.scene_lighting(scene)
        if lit is not None:
            self.assertTrue(np.isfinite(lit).all(), "scene lighting not finite")
        vals = self.nodes.group_values()
        if vals is not None:
            self.assertTrue(np.isfinite(vals).all(), "lighting group values not finite")

    DC = 0.5 / math.sqrt(math.pi)       # y_0: the unshadowed transfer's DC term (1/pi) int y_0 cos

    def _plausible_transfer(self, key, me, zeros_said=False):
        """The values a bake wrote, against the plain reference every vertex has: the unshadowed transfer's DC
        term y_0 (the visible cosine-weighted fraction is at most 1; an Unshadowed bake's is exactly 1 wherever the
        vertex has a normal, else 0). Every channel's DC term lies in [0, y_0] (plus bounced light, at most one
        more y_0 per bounce at these scenes' albedos), and a mesh with faces has some nonzero vertex (unless the
        bake said its vertices have no normal), so a bake that writes zeros, NaN-free garbage or doubled values
        fails here, not only one that writes NaN."""
        T, meta = self.vertex_store.read_transfer(me)
        if not len(T):
            return
        n2 = int(meta["order"]) ** 2
        dc = T[:, ::n2][:, :int(meta["channels"])].astype(np.float64)
        top = self.DC * (1 + int(meta.get("bounces", 0)) if key == "bake_interreflected" else 1)
        self.assertGreaterEqual(float(dc.min()), -0.02 * self.DC, f"{me.name}: negative visible fraction")
        self.assertLessEqual(float(dc.max()), top * 1.02, f"{me.name}: more light than the open sky gives")
        if len(me.polygons) and not zeros_said:
            self.assertGreater(float(np.abs(dc).max()), 0.01 * self.DC, f"{me.name}: a bake of zeros")
        if key == "bake_unshadowed":
            lit = dc[:, 0][np.abs(dc[:, 0]) > 1e-6]
            np.testing.assert_allclose(lit, self.DC, rtol=1e-3, err_msg=f"{me.name}: unshadowed DC term")

    def _restored(self, before):
        after = R.snapshot()
        self.assertEqual(R.diff(before["objects"], after["objects"]), [], "remove_shading did not restore the slots")
        for name, me in before["meshes"].items():
            self.assertEqual(me["materials"], after["meshes"][name]["materials"], f"mesh {name}: materials")
        user_mats = {k: v for k, v in before["materials"].items()}
        now = {k: v for k, v in after["materials"].items() if k in user_mats}
        for k, v in user_mats.items():
            v = dict(v, users=None)
            self.assertEqual(R.diff(v, dict(now.get(k, {}), users=None)), [], f"material {k} changed")
        self.assertFalse([m.name for m in self.bpy.data.materials if self.shading.is_prt_material(m) and m.users == 0],
                         "unused PRT copies left behind")

    # the matrix --------------------------------------------------------------------------------------------------

    def run_case(self, name, spec):
        build_fn, expect = spec[0], _expand(spec[1])
        opts = spec[2] if len(spec) > 2 else {}
        for key, (op, kw, prep) in OPS.items():
            with self.subTest(case=name, op=key):
                TestRobustnessMatrix.subtests += 1
                harness.reset()
                env = {}
                build_fn(env)
                self._prep(prep, env)
                if opts.get("after_prep"):
                    opts["after_prep"](env)
                kwargs = dict(kw)
                if op == "load_hdri":
                    kwargs["filepath"] = env.get("hdri", hdri("good"))
                for k, v in opts.get("kw", {}).items():
                    if k in getattr(self.bpy.ops.prt, op).get_rna_type().properties:
                        kwargs[k] = v
                before = R.snapshot()
                outcome = R.run_op(op, **kwargs)
                exp = expect.get(key, DEFAULT.get(key, OK))
                if "Traceback" in outcome.output + outcome.message:
                    self.fail(f"Python error: {outcome.output[-1500:]}")
                kind, frag = (exp, "") if exp == OK else exp
                if kind in (OK, "warn"):
                    self.assertEqual(outcome.status, 'FINISHED', f"expected success: {outcome}")
                    if kind == "warn":
                        self.assertTrue(any(frag.lower() in w.lower() for w in outcome.warnings),
                                        f"expected a warning with {frag!r}: {outcome}")
                    self._finite_everything(key, outcome)
                    if key == "remove_shading" and "before_shading" in env:
                        self._restored(env["before_shading"])
                else:
                    want = 'POLL' if kind == "poll" else 'CANCELLED'
                    self.assertEqual(outcome.status, want, f"expected {kind} {frag!r}: {outcome}")
                    self.assertTrue(any(f.lower() in outcome.message.lower() for f in frag.split("|")),
                                    f"unclear message, expected {frag!r}: {outcome}")
                    after = R.snapshot()
                    self.assertEqual(R.diff(before, after), [], "a refusal changed the scene")
                if opts.get("check"):
                    opts["check"](self, key, outcome)


def _make_test(name, spec):
    def test(self):
        self.run_case(name, spec)
    test.__doc__ = f"hostile case: {name}"
    return test


for _i, (_name, _spec) in enumerate(CASES.items()):
    _slug = "".join(c if c.isalnum() else "_" for c in _name.lower()).strip("_")
    setattr(TestRobustnessMatrix, f"test_{_i:02d}_{_slug}", _make_test(_name, _spec))


if __name__ == "__main__":
    unittest.main()
