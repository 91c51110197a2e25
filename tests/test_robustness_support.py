"""Shared helpers for the robustness suites (no tests here): running an operator and classifying what it did,
a byte-level snapshot of everything a user could lose, hostile scene builders.

- :func:`run_op` calls ``bpy.ops.prt.<name>`` and returns an :class:`Outcome`: ``FINISHED`` (with the warnings it
  reported), ``CANCELLED`` (with the error text: in background ``bpy.ops`` raises RuntimeError carrying the report),
  or ``POLL`` (poll() False, with the poll message). Reports are read from the process's stdout (fd 1/2), where
  Blender prints them in background mode, so this works under pytest and inside a Blender binary alike.
- :func:`snapshot` returns a comparable structure of every mesh (positions, every attribute's name/domain/type/bytes,
  custom properties, materials), every material (node tree signature: nodes, properties, socket values, links), every
  world (node tree, color), node groups (with their keyframes), objects' material slots and the scene's PRT storage.
"""

import contextlib
import ctypes
import io
import math
import os
import sys
import tempfile
import unittest

import numpy as np

import harness


def bpy():
    import bpy as _bpy
    return _bpy


# ----------------------------------------------------------------------------------------------------------------
# Running operators

try:
    _LIBC = ctypes.CDLL(None)
except OSError:                                   # pragma: no cover - non-POSIX
    _LIBC = None


def _flush():
    sys.stdout.flush()
    sys.stderr.flush()
    if _LIBC is not None:
        _LIBC.fflush(None)


def reported(call, **kw):
    """(result, the operator's report) of ``call(**kw)`` (an operator): an error report, which bpy raises as a
    RuntimeError in background, gives ({'CANCELLED'}, its text)."""
    out = []
    try:
        with captured_output(out):
            result = call(**kw)
    except RuntimeError as ex:
        return {'CANCELLED'}, str(ex)
    return result, out[0]


@contextlib.contextmanager
def captured_output(out):
    """Capture everything printed: fd 1 and 2 (C output) and ``sys.stdout``/``sys.stderr`` (bpy.ops writes its
    reports through Python's sys.stdout, which pytest replaces); append the text to ``out`` on exit."""
    _flush()
    saved = [os.dup(1), os.dup(2)]
    saved_py = sys.stdout, sys.stderr
    py = io.StringIO()
    with tempfile.TemporaryFile(mode="w+b") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        sys.stdout = sys.stderr = py
        try:
            yield
        finally:
            sys.stdout, sys.stderr = saved_py
            _flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for s in saved:
                os.close(s)
            f.seek(0)
            out.append(py.getvalue() + f.read().decode("utf-8", errors="replace"))


class Outcome:
    """What an operator call did: status ('FINISHED', 'CANCELLED', 'POLL', 'CRASH'), message, warnings, infos."""

    def __init__(self, status, message="", warnings=(), infos=(), output=""):
        self.status = status
        self.message = message
        self.warnings = list(warnings)
        self.infos = list(infos)
        self.output = output

    def text(self):
        return "\n".join([self.message] + self.warnings + self.infos)

    def __repr__(self):
        return (f"Outcome({self.status}, {self.message[:500]!r}, warnings={[w[:200] for w in self.warnings]}, "
                f"infos={[i[:200] for i in self.infos]})")


def _reports(text, kind):
    tag = f"{kind}: "
    return [line[len(tag):] for line in text.splitlines() if line.startswith(tag)]


def run_op(name, **kw):
    """Call ``bpy.ops.prt.<name>(**kw)`` (EXEC_DEFAULT) and classify what happened."""
    op = getattr(bpy().ops.prt, name)
    if not op.poll():
        try:
            op(**kw)
        except RuntimeError as ex:
            msg = str(ex)
            marker = "poll()"
            msg = msg.split(marker, 1)[1].strip() if marker in msg else msg
            return Outcome('POLL', msg)
        return Outcome('CRASH', "poll() was False but the operator ran")
    out = []
    status, message = None, ""
    with captured_output(out):
        try:
            result = op(**kw)
            status = 'FINISHED' if result == {'FINISHED'} else 'CANCELLED'
        except RuntimeError as ex:
            status, message = 'CANCELLED', str(ex).strip()
    text = out[0]
    if status == 'CANCELLED' and not message:
        errors = _reports(text, "Error") or _reports(text, "Warning")
        message = errors[0] if errors else ""
    if message.startswith("Error: "):
        message = message[len("Error: "):]
    return Outcome(status, message, _reports(text, "Warning"), _reports(text, "Info"), text)


# ----------------------------------------------------------------------------------------------------------------
# Snapshots

_ATTR_WIDTH = {'FLOAT': 1, 'INT': 1, 'BOOLEAN': 1, 'INT8': 1, 'FLOAT2': 2, 'INT32_2D': 2, 'FLOAT_VECTOR': 3,
               'FLOAT_COLOR': 4, 'BYTE_COLOR': 4, 'QUATERNION': 4, 'FLOAT4X4': 16}
_ATTR_KEY = {'FLOAT_VECTOR': "vector", 'FLOAT2': "vector", 'FLOAT_COLOR': "color", 'BYTE_COLOR': "color"}
_SKIP_PROPS = {"rna_type", "select", "dimensions", "is_active_output", "internal_links", "warning_propagation"}


def _value(v):
    """A comparable, exact form of an RNA/ID property value."""
    if hasattr(v, "to_dict"):
        return ("dict", sorted((k, _value(x)) for k, x in v.to_dict().items()))
    if isinstance(v, dict):
        return ("dict", sorted((k, _value(x)) for k, x in v.items()))
    if hasattr(v, "to_list"):
        v = v.to_list()
    if isinstance(v, float):
        return np.float64(v).tobytes()
    if isinstance(v, str) or v is None or isinstance(v, (bool, int)):
        return v
    if hasattr(v, "name") and hasattr(v, "bl_rna"):
        return ("ID", type(v).__name__, v.name)
    if hasattr(v, "__len__"):
        return tuple(_value(x) for x in v)
    return repr(v)


def _id_props(idb):
    return sorted((k, _value(idb[k])) for k in idb.keys())


def _attribute_values(attr):
    n = len(attr.data)
    width = _ATTR_WIDTH.get(attr.data_type)
    if width is None:
        return ("unread", attr.data_type)
    if attr.data_type == 'FLOAT4X4' or attr.data_type == 'QUATERNION':
        buf = np.empty(n * width, dtype=np.float32)
        attr.data.foreach_get("value", buf)
        return buf.tobytes()
    key = _ATTR_KEY.get(attr.data_type, "value")
    dt = np.float32 if attr.data_type.startswith(('FLOAT', 'BYTE')) else (bool if attr.data_type == 'BOOLEAN'
                                                                           else np.int32)
    buf = np.empty(n * width, dtype=dt)
    attr.data.foreach_get(key, buf)
    return buf.tobytes()


def mesh_signature(me):
    attrs = []
    for name in sorted(a.name for a in me.attributes):
        a = me.attributes[name]
        attrs.append((name, a.domain, a.data_type, _attribute_values(a)))
    ca = me.color_attributes
    return dict(
        counts=(len(me.vertices), len(me.edges), len(me.polygons), len(me.loops)),
        attributes=attrs,
        props=_id_props(me),
        materials=tuple(m.name if m is not None else None for m in me.materials),
        active_color=getattr(ca, "active_color_name", None),
        render_color_index=getattr(ca, "render_color_index", None),
        uv=tuple(u.name for u in me.uv_layers),
    )


def node_signature(node):
    parts = [node.bl_idname, node.mute, node.label, getattr(node.parent, "name", None)]
    for prop in node.bl_rna.properties:
        ident = prop.identifier
        if ident in _SKIP_PROPS:
            continue
        try:
            v = getattr(node, ident)
        except Exception:
            continue
        if prop.type == 'COLLECTION':
            continue
        if prop.type == 'POINTER':
            parts.append((ident, getattr(v, "name", None) if v is not None else None))
            continue
        parts.append((ident, _value(v)))
    for sockets in (node.inputs, node.outputs):
        for s in sockets:
            v = s.default_value if hasattr(s, "default_value") else None
            parts.append((s.identifier, s.name, s.hide, s.enabled if hasattr(s, "enabled") else None, _value(v)))
    return tuple(parts)


def tree_signature(tree):
    if tree is None:
        return None
    nodes = tuple((n.name, node_signature(n)) for n in sorted(tree.nodes, key=lambda n: n.name))
    links = tuple(sorted((l.from_node.name, l.from_socket.identifier, l.to_node.name, l.to_socket.identifier,
                          l.is_muted) for l in tree.links))
    iface = None
    if hasattr(tree, "interface"):
        iface = tuple((i.item_type, i.name, getattr(i, "in_out", None), getattr(i, "socket_type", None))
                      for i in tree.interface.items_tree)
    return dict(nodes=nodes, links=links, interface=iface, animation=animation_signature(tree))


def animation_signature(idb):
    ad = getattr(idb, "animation_data", None)
    if ad is None or ad.action is None:
        return None
    from importlib import import_module
    daytime = import_module(f"{harness.MODULE}.bake.lighting.daytime")
    curves = []
    for fc in daytime.fcurves(idb):
        curves.append((fc.data_path, fc.array_index,
                       tuple((tuple(k.co), k.interpolation) for k in fc.keyframe_points)))
    return (ad.action.name, tuple(sorted(curves)))


def snapshot():
    """Everything the add-on could damage: meshes, materials, worlds, node groups, objects' slots, scene storage."""
    b = bpy()
    b.context.view_layer.update()          # matrix_world is evaluated lazily: compare evaluated transforms
    d = b.data
    scenes = {}
    for sc in d.scenes:
        p = sc.prt
        scenes[sc.name] = dict(
            props=_id_props(sc), world=sc.world.name if sc.world else None,
            prt=(p.order, _value(p.strength), _value(tuple(p.env_rotation)), p.lighting_source, p.lighting_hash,
                 tuple((k.name, k.frame, k.filepath, _value(k.strength), _value(k.rotation_z)) for k in p.time_keys),
                 p.time_key_index))
    return dict(
        meshes={me.name: mesh_signature(me) for me in d.meshes},
        materials={m.name: dict(tree=tree_signature(m.node_tree), props=_id_props(m), diffuse=_value(
            tuple(m.diffuse_color)), users=m.users) for m in d.materials},
        worlds={w.name: dict(tree=tree_signature(w.node_tree), color=_value(tuple(w.color)),
                             use_nodes=w.use_nodes if b.app.version < (5, 0, 0) else None, props=_id_props(w)) for w in d.worlds},
        node_groups={g.name: tree_signature(g) for g in d.node_groups},
        objects={o.name: dict(slots=tuple((s.link, s.material.name if s.material else None)
                                          for s in o.material_slots),
                              data=o.data.name if o.data is not None else None, props=_id_props(o),
                              matrix=_value([tuple(r) for r in o.matrix_world]))
                 for o in d.objects},
        images=sorted(i.name for i in d.images),
        scenes=scenes,
    )


def diff(a, b, path=""):
    """A short description of the first differences between two snapshots (empty list when equal)."""
    out = []
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a:
                out.append(f"{path}/{k}: added")
            elif k not in b:
                out.append(f"{path}/{k}: removed")
            else:
                out.extend(diff(a[k], b[k], f"{path}/{k}"))
    elif a != b:
        if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b):
            for i, (x, y) in enumerate(zip(a, b)):
                if x != y:
                    label = x[0] if isinstance(x, tuple) and x and isinstance(x[0], str) else i
                    out.extend(diff(x, y, f"{path}[{label}]"))
        else:
            out.append(f"{path}: changed")
    return out[:20]


# ----------------------------------------------------------------------------------------------------------------
# Scene builders

def link(obj, collection=None):
    (collection or bpy().context.scene.collection).objects.link(obj)
    return obj


def mesh_object(name, verts, edges=(), faces=(), location=(0, 0, 0), smooth=True):
    b = bpy()
    me = b.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in verts], list(edges), list(faces))
    me.update()
    for p in me.polygons:
        p.use_smooth = smooth
    ob = b.data.objects.new(name, me)
    ob.location = location
    return link(ob)


def grid_object(name="Grid", cuts=4, size=2.0, location=(0, 0, 0), z=None):
    n = cuts + 1
    s = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(s, s, indexing="ij")
    Z = np.zeros_like(X) if z is None else z(X, Y)
    verts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    faces = [(i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1) for i in range(cuts)
             for j in range(cuts)]
    return mesh_object(name, verts, faces=faces, location=location)


def ico(name="Ico", radius=1.0, subdivisions=1, location=(0, 0, 0)):
    import test_bake_support
    return test_bake_support.bmesh_object(
        name, lambda bm, bmesh: bmesh.ops.create_icosphere(bm, subdivisions=subdivisions, radius=radius), location)


def principled(name, color=(0.8, 0.3, 0.2)):
    b = bpy()
    mat = b.data.materials.new(name)
    if b.app.version < (5, 0, 0):
        mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*color, 1.0)
    return mat


def select_only(objects, active=None):
    vl = bpy().context.view_layer
    for ob in vl.objects:
        ob.select_set(False)
    for ob in objects:
        try:
            ob.select_set(True)
        except RuntimeError:
            pass                        # not in the view layer
    vl.objects.active = active or (objects[0] if objects else None)


def new_world(name="World"):
    b = bpy()
    w = b.data.worlds.new(name)
    if b.app.version < (5, 0, 0):
        w.use_nodes = True
    return w


def image_world(img, name="Image World"):
    """A world Background <- Environment Texture(img); set on the scene."""
    w = new_world(name)
    tree = w.node_tree
    tree.nodes.clear()
    out = tree.nodes.new('ShaderNodeOutputWorld')
    bg = tree.nodes.new('ShaderNodeBackground')
    env = tree.nodes.new('ShaderNodeTexEnvironment')
    env.image = img
    tree.links.new(env.outputs["Color"], bg.inputs["Color"])
    tree.links.new(bg.outputs["Background"], out.inputs["Surface"])
    bpy().context.scene.world = w
    return w


def sky_pixels(h=16, w=32, value=None):
    """A smooth (H, W, 3) float32 sky (row 0 at the top), brighter up; ``value(px)`` may poke hostile values in."""
    z = np.sin((0.5 - (np.arange(h) + 0.5) / h) * math.pi)[:, None, None]
    px = np.broadcast_to(1.0 + 0.5 * z, (h, w, 3)).astype(np.float32).copy()
    if value is not None:
        value(px)
    return px


def float_image(name, px):
    """A generated float image holding (H, W, 3) pixels (row 0 at the top)."""
    b = bpy()
    h, w = px.shape[:2]
    img = b.data.images.new(name, w, h, alpha=True, float_buffer=True)
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[..., :3] = px
    img.pixels.foreach_set(rgba[::-1].ravel())
    return img


def write_hdri(path, px):
    """Write (H, W, 3) float32 pixels (row 0 = top) to an EXR file (OpenEXR module, else Blender's writer)."""
    try:
        import sh
        sh.write_exr(path, px)
        return path
    except ImportError:
        pass
    img = float_image("prt_tmp_write", px)
    img.filepath_raw = path
    img.file_format = 'OPEN_EXR'
    img.save()
    bpy().data.images.remove(img)
    return path


def tmp_file(name, content=None):
    path = harness.tmp_path(name)
    if content is not None:
        with open(path, "wb") as f:
            f.write(content)
    return path


def library_blend():
    """A .blend in the temp folder with one mesh object 'LibCube' (and its mesh 'LibMesh'); returns its path."""
    path = harness.tmp_path("prt_robust_library.blend")
    if os.path.exists(path):
        return path
    b = bpy()
    me = b.data.meshes.new("LibMesh")
    s = 0.5
    verts = [(x, y, z) for x in (-s, s) for y in (-s, s) for z in (-s, s)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    me.from_pydata(verts, [], faces)
    ob = b.data.objects.new("LibCube", me)
    coll = b.data.collections.new("LibCollection")
    coll.objects.link(ob)
    b.data.libraries.write(path, {ob, me, coll}, fake_user=True)
    b.data.objects.remove(ob)
    b.data.meshes.remove(me)
    b.data.collections.remove(coll)
    return path


def link_library(what="objects"):
    """Link LibCube (object) or LibCollection from the library .blend; returns the linked datablock."""
    b = bpy()
    path = library_blend()
    name = "LibCube" if what == "objects" else "LibCollection"
    with b.data.libraries.load(path, link=True) as (src, dst):
        setattr(dst, what, [name])
    return getattr(dst, what)[0]


class SkyCase(unittest.TestCase):
    """A fresh scene lit by the synthetic sky (converted to order-3 SH), with the add-on's modules at hand."""

    @classmethod
    def setUpClass(cls):
        harness.ensure_addon()
        import bpy
        cls.bpy = bpy
        cls.transfer = harness.addon_module("bake.transfer.engine")
        cls.storage = harness.addon_module("bake.store.vertex_store")
        cls.world = harness.addon_module("bake.lighting.world")
        cls.lighting = harness.addon_module("bake.lighting.lighting")
        cls.ops_bake = harness.addon_module("operators.bake")

    def setUp(self):
        self.scene = harness.reset()
        image_world(float_image("sky", sky_pixels()))
        out = []
        with captured_output(out):
            self.world.convert_and_store(self.scene, 3, force=True)
