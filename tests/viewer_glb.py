"""A minimal .glb writer of PRTBAKE_transfer (docs/gltf.md, version 1) for vertex bakes: meshes in world space,
the scene camera, base colors, the root lighting and daytime keys. Only for developing the viewer before the
add-on's exporter landed; the tests use the real exporter."""

import json
import math
import struct

import numpy as np

import harness


def _blender_to_gltf(p):
    p = np.asarray(p, dtype=np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


class _Buf:
    def __init__(self):
        self.data = bytearray()
        self.views, self.accessors = [], []

    def add(self, arr, ctype, atype, normalized=False, target=None, minmax=False):
        arr = np.ascontiguousarray(arr)
        while len(self.data) % 4:
            self.data.append(0)
        view = dict(buffer=0, byteOffset=len(self.data), byteLength=arr.nbytes)
        if target:
            view["target"] = target
        self.data += arr.tobytes()
        self.views.append(view)
        acc = dict(bufferView=len(self.views) - 1, componentType=ctype, count=int(arr.shape[0]), type=atype)
        if normalized:
            acc["normalized"] = True
        if minmax:
            acc["min"] = arr.min(axis=0).tolist()
            acc["max"] = arr.max(axis=0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def write(path, scene, objects):
    import bpy
    vs = harness.addon_module("bake.store.vertex_store")
    lighting = harness.addon_module("bake.lighting.lighting")
    daytime = harness.addon_module("bake.lighting.daytime")
    buf = _Buf()
    nodes, meshes, materials = [], [], []
    dg = bpy.context.evaluated_depsgraph_get()
    for ob in objects:
        me = ob.data
        meta = vs.read_meta(me)
        flat, meta = vs._read_flat(me, meta)
        order, C = int(meta["order"]), int(meta["channels"])
        S = int(meta.get("suns", 0)) + len(meta.get("lamps", []) or [])
        emission = bool(int(meta.get("emission", 0)))
        K = C * (order * order + S) + (3 if emission else 0)
        ev = ob.evaluated_get(dg).data
        ev.calc_loop_triangles()
        co = np.empty(len(ev.vertices) * 3, np.float32)
        ev.vertices.foreach_get("co", co)
        M = np.array(ob.matrix_world)
        P = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
        tri = np.empty(len(ev.loop_triangles) * 3, np.int32)
        ev.loop_triangles.foreach_get("vertices", tri)
        A = -(-K // 4)
        vals = np.zeros((len(P), 4 * A))
        vals[:, :K] = flat[:, :K]
        lo, hi = vals.min(axis=0), vals.max(axis=0)
        scale = hi - lo
        codes = np.where(scale > 0, np.round((vals - lo) / np.where(scale > 0, scale, 1) * 65535), 0).astype(np.uint16)
        attrs = {"POSITION": buf.add(_blender_to_gltf(P).astype(np.float32), 5126, "VEC3", target=34962, minmax=True)}
        names = []
        for j in range(A):
            names.append(f"_PRT_T{j}")
            attrs[names[-1]] = buf.add(codes[:, 4 * j:4 * j + 4], 5123, "VEC4", normalized=True, target=34962)
        idx = buf.add(tri.astype(np.uint32), 5125, "SCALAR", target=34963)
        mat = ob.material_slots[0].material if ob.material_slots else None
        orig = mat.get("prt_original") if mat is not None else None
        src = orig if orig is not None else mat
        color = [0.8, 0.8, 0.8, 1.0]
        if src is not None and src.node_tree is not None:
            for n in src.node_tree.nodes:
                if n.type in ('BSDF_PRINCIPLED', 'BSDF_DIFFUSE'):
                    color = list(n.inputs[0].default_value)
        materials.append(dict(name=ob.name, pbrMetallicRoughness=dict(baseColorFactor=color, metallicFactor=0.0)))
        cols = [{"sun": s} for s in range(int(meta.get("suns", 0)))]
        ext = dict(target="VERTICES", mode=meta["mode"], order=order, channels=C, values=K, columns=cols,
                   emission=emission, stale="", attributes=names,
                   decode=dict(scale=scale.tolist(), offset=lo.tolist()))
        meshes.append(dict(name=ob.name, primitives=[dict(attributes=attrs, indices=idx, material=len(materials) - 1,
                                                          extensions={"PRTBAKE_transfer": ext})]))
        nodes.append(dict(name=ob.name, mesh=len(meshes) - 1))
    cam = scene.camera
    r = scene.render
    aspect = r.resolution_x / r.resolution_y
    xfov = cam.data.angle_x if aspect >= 1 else cam.data.angle
    yfov = 2 * math.atan(math.tan(cam.data.angle / 2) / aspect) if aspect >= 1 else cam.data.angle
    Cm = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)
    Mw = Cm @ np.array(cam.matrix_world)
    nodes.append(dict(name=cam.name, camera=0, matrix=Mw.T.ravel().tolist()))
    del xfov
    n = lighting.lighting_order(scene)
    cur = daytime.current_lighting(scene) if daytime.is_animated() else lighting.scene_lighting(scene)
    root = dict(version=1, yUp=True, order=n, frame=scene.frame_current,
                lighting=np.asarray(cur).ravel().tolist(), raw=lighting.raw_lighting(scene).ravel().tolist(),
                strength=float(scene.prt.strength),
                envRotation=dict(euler=list(scene.prt.env_rotation),
                                 matrix=np.array(scene.prt.env_rotation.to_matrix()).ravel().tolist()),
                suns=[dict(direction=list(map(float, d)), flux=list(map(float, f)), discRadius=0.0, limbDarkening=0.0)
                      for d, f in lighting.scene_suns(scene)])
    if daytime.is_animated():
        keys = []
        for f in daytime.keyed_frames():
            keys.append(dict(frame=float(f), time=f / r.fps, lighting=np.asarray(daytime.lighting_at(f)).ravel().tolist(),
                             sunFlux=[], interpolation="LINEAR"))
        root["daytime"] = dict(fps=float(r.fps), keys=keys)
    gltf = dict(asset=dict(version="2.0", generator="PRT Bake tests (viewer_glb.py)"), scene=0,
                scenes=[dict(nodes=list(range(len(nodes))))], nodes=nodes, meshes=meshes, materials=materials,
                cameras=[dict(type="perspective", perspective=dict(yfov=yfov, aspectRatio=aspect, znear=0.05,
                                                                    zfar=100.0))],
                accessors=buf.accessors, bufferViews=buf.views, buffers=[dict(byteLength=len(buf.data))],
                extensionsUsed=["PRTBAKE_transfer"], extensions={"PRTBAKE_transfer": root})
    js = json.dumps(gltf).encode()
    js += b" " * (-len(js) % 4)
    bin_ = bytes(buf.data) + b"\0" * (-len(buf.data) % 4)
    with open(path, "wb") as f:
        f.write(struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(js) + 8 + len(bin_)))
        f.write(struct.pack("<II", len(js), 0x4E4F534A) + js)
        f.write(struct.pack("<II", len(bin_), 0x004E4942) + bin_)
    return path
