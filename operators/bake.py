# SPDX-License-Identifier: GPL-3.0-or-later
"""Transfer operators: bake (modal with progress, or run to the end), apply lighting, clear, select stale."""

import math
import time

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..bake import schema
from ..bake.errors import BakeError, PRTError
from ..bake.scene import uvmaps
from ..bake.lighting import daytime, lighting
from ..bake.store import texel_store, vertex_store
from ..bake.transfer import engine, lightmap, planning, targets
from ..bake.shading import material, relight, stale
from ..bake.state import props, status


class Undoable:
    """Operators that change data: undoable, and registered (Adjust Last Operation) unless they say otherwise."""
    bl_options = {'REGISTER', 'UNDO'}


def _selected_meshes(context):
    return [ob for ob in context.selected_objects if ob.type == 'MESH']


def _baked(context):
    return [ob for ob in _selected_meshes(context) if vertex_store.is_baked(ob.data) or texel_store.is_baked(ob.data)]


NO_LIGHTING = "The scene has no SH lighting: run Convert World first"


def refuse(cls, message):
    """A poll's "no", with the reason Blender shows on the disabled button. (Each operator keeps its own
    ``bl_idname``/``bl_label``/``poll``: that is Blender's idiom, not repetition to fold.)"""
    cls.poll_message_set(message)
    return False


def _poll_selection(cls, context, need_baked=False):
    if context.scene is None or context.view_layer is None:
        return False
    if context.mode != 'OBJECT':
        return refuse(cls, "Switch to Object Mode first (Tab): PRT works on the meshes as Object Mode sees them")
    if not context.selected_objects:
        return refuse(cls, "Nothing is selected: select the mesh objects")
    if not _selected_meshes(context):
        return refuse(cls, "No mesh object is selected")
    if need_baked and not _baked(context):
        return refuse(cls, "No selected object has a PRT bake: run Bake Transfer first")
    return True


def _fmt_time(seconds):
    seconds = max(0, int(seconds + 0.5))
    return f"{seconds // 60}:{seconds % 60:02d}"


def finish_message(result):
    """The one-line report of a bake: what was baked, the automatic choices, rays per vertex, time."""
    s = result.settings
    n = len(result.objects)
    parts = []
    if result.auto_order is not None:
        a = result.auto_order
        pred = "" if a["predicted"] is None else f", predicted irradiance error {100 * a['predicted']:.2f}%"
        parts.append(f"automatic order {a['order']} from {a['basis']} (budget {s.error_budget:g}%{pred})")
        capped = planning.capped_message(a)
        if capped:
            parts.append(capped)
    if result.auto_bounces:
        parts.append(auto_bounces_phrase(result.auto_bounces, s.error_budget))
    if result.rays:
        texels = s.samples_of('TEXEL')
        per = f" per vertex, {texels} per texel" if texels != s.samples and result.texel_objects else ""
        how = f" (adaptive, max {s.samples}{per}" + (", automatic" if result.auto_samples else "") + ")" \
            if s.adaptive else (f" ({s.samples}{per}, automatic)" if result.auto_samples else "")
        parts.append(f"{result.rays_per_vertex:.1f} rays/vertex{how}")
    if len(result.sun_directions):
        parts.append(f"{len(result.sun_directions)} sun visibilit{'ies' if len(result.sun_directions) > 1 else 'y'}")
    if result.lamps:
        parts.append(f"{len(result.lamps)} lamp{'s' if len(result.lamps) > 1 else ''}")
    if result.no_ray_objects:
        parts.append(f"no rays for {', '.join(result.no_ray_objects)} (convex, isolated)")
    how = {'GEOMETRY_NODES': "Geometry Nodes, every core", 'BVH': "BVHTree, one core",
           'EMBREE': "Embree, every core"}.get(result.backend)
    rate = f", {result.rays_per_second / 1e6:.2f} M rays/s" + (f" ({how})" if how else "") if result.rays else ""
    extra = ("; " + "; ".join(parts)) if parts else ""
    return (f"Baked {s.mode.lower()} order-{s.order} transfer of {n} object{'s' if n != 1 else ''} in "
            f"{result.seconds:.1f} s ({result.rays:,} rays{rate}){extra}")


def auto_bounces_phrase(info, budget):
    """What the automatic bounce count chose (``BakeResult.auto_bounces``), for the report."""
    n, rest = info["bounces"], info.get("remaining")
    est = "" if rest is None or not math.isfinite(rest) else f", light still to come {100 * rest:.2f}%"
    if n >= info.get("most", n + 1) and (rest is None or rest >= budget / 100.0):
        return f"automatic bounces stopped at the most, {n}{est} (over the {budget:g}% budget)"
    return f"automatic bounces: {n} (budget {budget:g}%{est})"


class PRT_OT_bake_transfer(bpy.types.Operator):
    """Bake SH transfer (shadowing and interreflections) of the selected mesh objects into color attributes"""
    bl_idname = "prt.bake_transfer"
    bl_label = "Bake Transfer"
    bl_options = {'UNDO'}          # no REGISTER: Adjust Last Operation would re-run a blocking bake

    order: IntProperty(name="Order", description="Detail of the baked shadows and bounces (order n stores n*n values "
                       "per channel; 0 = automatic: the lowest order meeting the error budget for the scene's "
                       "lighting). Eevee shades up to order 7 (Shadowed) and 4 (Interreflected). Default: the "
                       "scene's Bake settings", default=schema.DEFAULT_ORDER, min=0, max=schema.MAX_ORDER, soft_max=8)
    error_budget: FloatProperty(name="Error Budget", description="Automatic order: largest predicted error of the "
                                "light on the surfaces, percent", default=schema.DEFAULT_BUDGET, min=0.01,
                                soft_max=10.0, subtype='PERCENTAGE')
    samples: IntProperty(name="Samples", description="Rays per vertex: more rays, less noise (the maximum with "
                         "Adaptive; a power of two is best). 0 = automatic: "
                         f"{schema.DENOISED_SHADOWED_SAMPLES} for Shadowed with Denoise, else "
                         f"{schema.DEFAULT_SAMPLES}; per light-map texel {schema.DENOISED_TEXEL_SAMPLES} with Denoise",
                         default=schema.AUTO_SAMPLES, min=0, soft_max=4096)
    adaptive: BoolProperty(name="Adaptive", description="Cast rays in doubling batches and stop per vertex once "
                           "nothing was hit or the result has settled", default=True)
    auto_mode: BoolProperty(name="No Rays for Unoccluded Objects", description="Convex objects that nothing else "
                            "can shade get their exact unshadowed transfer without casting rays", default=False)
    denoise: BoolProperty(name="Denoise", description="Average each vertex's sampling noise with its neighbours', "
                          "as far as the noise explains their difference (vertex bakes)", default=True)
    mode: EnumProperty(name="Mode", default='SHADOWED', items=schema.BAKE_MODES,
                       description="What the transfer captures: shadows, and light bounced between surfaces")
    bounces: IntProperty(name="Bounces", description="Times light bounces between the surfaces (Interreflected; "
                         "-1 = automatic: until the light still to come is under the error budget). Default: the "
                         "scene's Bake settings", default=schema.DEFAULT_BOUNCES, min=schema.AUTO_BOUNCES, soft_max=8)
    target: EnumProperty(name="Target", default='AUTO', description="Where the transfer is stored",
                         items=schema.BAKE_TARGETS)
    resolution: IntProperty(name="Resolution", description=schema.RESOLUTION_DESCRIPTION,
                            default=schema.DEFAULT_RESOLUTION, soft_min=16, soft_max=4096)
    texel_density: FloatProperty(name="Texels per Metre", description=schema.DENSITY_DESCRIPTION,
                                 default=schema.DEFAULT_TEXEL_DENSITY, soft_min=0.0, soft_max=256.0)
    uv_map: StringProperty(name="UV Map", description=schema.UV_MAP_DESCRIPTION, default="")

    _timer = None
    _job = None
    _workspace = None
    _notes = ()

    @classmethod
    def poll(cls, context):
        if BakeJob.current is not None:
            return refuse(cls, "A bake is running: press Esc to cancel it")
        return _poll_selection(cls, context)

    def _settings(self):
        return engine.BakeSettings(order=self.order, samples=self.samples, mode=self.mode, bounces=self.bounces,
                                     adaptive=self.adaptive, error_budget=self.error_budget,
                                     auto_mode=self.auto_mode, denoise=self.denoise)

    def _steps(self, context, objects):
        settings = self._settings()
        plan = planning.build_plan(context.scene, settings)
        self._notes = plan.notes        # a fixed order above a renderer's limit: said before the bake starts
        return targets.target_steps(context, objects, settings, self.target, self.resolution, self.uv_map,
                                  self.texel_density, plan=plan)

    def _finish(self, context, result):
        baked = [context.scene.objects.get(r.name) for r in result.objects]
        stale.record(context.scene, context.view_layer, [ob for ob in baked if ob is not None])
        for w in result.warnings:
            self.report({'WARNING'}, w)
        self.report({'INFO'}, finish_message(result))
        for line in lightmap.report_lines(result):
            self.report({'INFO'}, line)
        return {'FINISHED'}

    def execute(self, context):
        props.seed_operator(self, props.bake_operator_values(context.scene.prt))
        objects = _selected_meshes(context)
        last = [0.0]

        def progress(fraction, message, rays):
            now = time.perf_counter()
            if now - last[0] >= 1.0 or fraction >= 1.0:
                last[0] = now
                print(f"PRT bake: {fraction * 100:5.1f}% {message} ({rays:,} rays)")

        try:
            result = engine.run(self._steps(context, objects), progress)
        except PRTError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        return self._finish(context, result)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        props.seed_operator(self, props.bake_operator_values(context.scene.prt))
        try:
            objects = _selected_meshes(context)
            self._job = BakeJob(context, objects, self._settings(), self._steps(context, objects))
        except PRTError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        for note in self._notes:
            self.report({'WARNING'}, note)
        wm = context.window_manager      # no progress_begin: the bake is not blocking, the cursor stays normal
        self._timer = wm.event_timer_add(0.02, window=context.window)
        self._workspace = context.workspace
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _cleanup(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        workspace = self._workspace or context.workspace
        if workspace is not None:
            workspace.status_text_set(None)     # on the workspace it was set on, whichever is active now

    def modal(self, context, event):
        job = self._job
        if (event.type == 'ESC' and event.value == 'PRESS') or job.cancel_requested:
            job.cancel(context)
            self._cleanup(context)
            self.report({'WARNING'}, "Bake cancelled: nothing was changed")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            result = job.step(context)
        except PRTError as ex:
            self._cleanup(context)
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        except Exception:
            self._cleanup(context)
            raise
        if result is not None:
            self._cleanup(context)
            return self._finish(context, result)
        workspace = self._workspace or context.workspace
        if workspace is not None:
            workspace.status_text_set(f"PRT bake {job.status}  (Esc to cancel)")
        return {'RUNNING_MODAL'}


class BakeJob:
    """A running bake: advances ``engine.bake_steps`` one step at a time and mirrors its progress in
    ``window_manager.prt_progress`` / ``prt_progress_text`` (drawn by the Bake panel). The modal operator drives it;
    tests drive it directly (timers never fire headless). Only one job runs at a time (``BakeJob.current``).
    """

    current = None

    def __init__(self, context, objects, settings, steps=None):
        if BakeJob.current is not None:
            raise BakeError("A bake is already running: press Esc to cancel it")
        self._steps = engine.bake_steps(context, objects, settings) if steps is None else steps
        self._t0 = time.perf_counter()
        self.fraction = 0.0
        self.status = "starting"
        self.cancel_requested = False
        BakeJob.current = self
        self._publish(context, 0.0, "Starting")

    def step(self, context):
        """Advance one step; returns the BakeResult when done, else None."""
        try:
            fraction, message, rays = next(self._steps)
        except StopIteration as stop:
            self._end(context)
            return stop.value
        except BaseException:
            self._end(context)
            raise
        elapsed = time.perf_counter() - self._t0
        rate = rays / elapsed if elapsed > 0 else 0.0
        eta = elapsed * (1.0 - fraction) / fraction if fraction > 0 else 0.0
        self.fraction = fraction
        self.status = f"{fraction * 100:.0f}%  {message}  {rate / 1e6:.2f} M rays/s  ETA {_fmt_time(eta)}"
        self._publish(context, fraction, self.status)
        return None

    def cancel(self, context):
        """Stop the bake: nothing was written, every mesh is as before."""
        self._steps.close()
        self._end(context)

    def _end(self, context):
        if BakeJob.current is self:
            BakeJob.current = None
        self._publish(context, -1.0, "")

    @staticmethod
    def _publish(context, fraction, text):
        wm = context.window_manager
        if hasattr(wm, "prt_progress"):
            wm.prt_progress = fraction
            wm.prt_progress_text = text
        for window in getattr(wm, "windows", ()):
            for area in window.screen.areas:
                if area.type == 'VIEW_3D':
                    for region in area.regions:
                        if region.type == 'UI':
                            region.tag_redraw()


class PRT_OT_bake_cancel(bpy.types.Operator):
    """Stop the running bake; nothing is changed"""
    bl_idname = "prt.bake_cancel"
    bl_label = "Cancel Bake"

    @classmethod
    def poll(cls, context):
        if BakeJob.current is None:
            return refuse(cls, "No bake is running")
        return True

    def execute(self, context):
        BakeJob.current.cancel_requested = True
        return {'FINISHED'}


class PRT_OT_apply_lighting(Undoable, bpy.types.Operator):
    """Write the selected baked objects' lighting under the scene's SH lighting into the "prt_lighting" attribute"""
    bl_idname = "prt.apply_lighting"
    bl_label = "Apply Lighting"

    @classmethod
    def poll(cls, context):
        if not _poll_selection(cls, context, need_baked=True):
            return False
        if lighting.lighting_order(context.scene) == 0 and not daytime.is_animated():
            return refuse(cls, NO_LIGHTING)
        return True

    def execute(self, context):
        out = relight.apply_lighting(context.scene, _baked(context), context.view_layer)
        for e in out.errors:               # a refusal writes nothing
            self.report({'ERROR'}, e)
        for w in out.warnings:
            self.report({'WARNING'}, w)
        if out.errors or not out.done:
            return {'CANCELLED'}
        n = len(out.done)
        self.report({'INFO'}, f"Applied lighting to {n} object{'s' if n != 1 else ''}")
        return {'FINISHED'}


class PRT_OT_clear_transfer(Undoable, bpy.types.Operator):
    """Remove the bake from the selected objects: the transfer attributes, the bake record, the PRT materials
(the original materials come back) and the UV map made for a light map"""
    bl_idname = "prt.clear_transfer"
    bl_label = "Clear Transfer"

    @classmethod
    def poll(cls, context):
        return _poll_selection(cls, context, need_baked=True)

    def execute(self, context):
        baked = _baked(context)
        material.remove(baked)
        for ob in baked:
            texel_store.clear(ob.data)
            uvmaps.remove(ob)                     # the UV map made for its light map, and its modifier
            vertex_store.clear_transfer(ob.data)
            stale.clear(ob)
            ob.data.update()
        n = len(baked)
        self.report({'INFO'}, f"Cleared the transfer of {n} object{'s' if n != 1 else ''}")
        return {'FINISHED'}


class PRT_OT_select_stale(Undoable, bpy.types.Operator):
    """Select the baked objects whose bake is out of date (moved, edited, or the meshes around them changed), ready
to bake again"""
    bl_idname = "prt.select_stale"
    bl_label = "Select Out-of-Date"

    @classmethod
    def poll(cls, context):
        if context.scene is None or context.view_layer is None or context.mode != 'OBJECT':
            return False
        return True

    def execute(self, context):
        found = status.stale_objects(context.scene, context.view_layer.objects, context.view_layer)
        if not found:
            self.report({'INFO'}, "Every baked object is up to date")
            return {'CANCELLED'}
        for ob in context.view_layer.objects:
            ob.select_set(ob in found)
        context.view_layer.objects.active = found[0]
        self.report({'INFO'}, f"Selected {len(found)} out-of-date object{'s' if len(found) != 1 else ''}: press "
                    "Bake")
        return {'FINISHED'}


class PRT_OT_bake_stale(bpy.types.Operator):
    """Bake again, with the Bake settings, every baked object whose bake is out of date (moved, edited, or the
meshes around them changed)"""
    bl_idname = "prt.bake_stale"
    bl_label = "Bake Out-of-Date"
    bl_options = {'UNDO'}

    @classmethod
    def poll(cls, context):
        if BakeJob.current is not None:
            return refuse(cls, "A bake is running: press Esc to cancel it")
        return context.scene is not None and context.view_layer is not None and context.mode == 'OBJECT'

    def invoke(self, context, event):
        return self._bake(context, 'INVOKE_DEFAULT')

    def execute(self, context):
        return self._bake(context, 'EXEC_DEFAULT')

    def _bake(self, context, how):
        if bpy.ops.prt.select_stale() != {'FINISHED'}:
            self.report({'INFO'}, "Every baked object is up to date")
            return {'CANCELLED'}
        groups = status.stale_bake_groups(context.selected_objects)
        if len(groups) == 1:          # each object keeps the target (and light-map size and UV map) it was baked to
            return bpy.ops.prt.bake_transfer(how, **groups[0][1])
        result = {'CANCELLED'}
        for objects, args in groups:  # light maps and vertex bakes: one bake each, one after the other
            for ob in context.view_layer.objects:
                ob.select_set(ob in objects)
            result = bpy.ops.prt.bake_transfer('EXEC_DEFAULT', **args)
            if result != {'FINISHED'}:
                return result
        return result


class PRT_OT_preview_lighting(Undoable, bpy.types.Operator):
    """Show the selected baked objects' lighting in Solid mode: Apply Lighting, then the viewport's Attribute color
on the "prt_lighting" attribute. Again: back to the Material color"""
    bl_idname = "prt.preview_lighting"
    bl_label = "Preview in Solid Mode"

    @classmethod
    def poll(cls, context):
        return PRT_OT_apply_lighting.poll(context)

    def execute(self, context):
        shading = getattr(getattr(context, "space_data", None), "shading", None)
        if shading is not None and shading.type == 'SOLID' and shading.color_type == 'VERTEX':
            shading.color_type = 'MATERIAL'          # the toggle's second press
            return {'FINISHED'}
        out = relight.apply_lighting(context.scene, _baked(context), context.view_layer)
        for e in out.errors:
            self.report({'ERROR'}, e)
        if out.errors or not out.done:
            return {'CANCELLED'}
        for ob in _baked(context):
            attr = ob.data.color_attributes.get(vertex_store.LIGHTING_ATTR)
            if attr is not None:
                ob.data.color_attributes.active_color = attr
        if shading is not None:
            shading.type, shading.color_type = 'SOLID', 'VERTEX'
        return {'FINISHED'}


PRESETS = {      # Bake panel presets: samples per vertex (AUTO_SAMPLES: Auto Samples), adaptive sampling, bounces
    'DRAFT': (32, True, 1),                      # (the order is left alone; AUTO_BOUNCES: Auto Bounces)
    'PREVIEW': (schema.AUTO_SAMPLES, True, schema.AUTO_BOUNCES),
    'FINAL': (1024, False, schema.AUTO_BOUNCES),
}


class PRT_OT_bake_preset(Undoable, bpy.types.Operator):
    """Set the bake's samples, adaptive sampling and bounces for a draft, a preview or a final bake"""
    bl_idname = "prt.bake_preset"
    bl_label = "Bake Preset"

    preset: EnumProperty(name="Preset", description="How much time the bake may take", items=(
        ('DRAFT', "Draft", "32 rays per vertex at most, 1 bounce: seconds, noisy"),
        ('PREVIEW', "Preview", f"Automatic samples ({schema.DENOISED_SHADOWED_SAMPLES} or {schema.DEFAULT_SAMPLES} "
         "rays per vertex at most), automatic bounces (the defaults)"),
        ('FINAL', "Final", "1024 rays for every vertex, automatic bounces: slow, clean"),
    ))

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def execute(self, context):
        s = context.scene.prt
        samples, s.bake_adaptive, bounces = PRESETS[self.preset]
        s.bake_auto_samples = samples == schema.AUTO_SAMPLES
        if not s.bake_auto_samples:
            s.bake_samples = samples
        s.bake_auto_bounces = bounces == schema.AUTO_BOUNCES
        if not s.bake_auto_bounces:
            s.bake_bounces = bounces
        return {'FINISHED'}


classes = (PRT_OT_bake_transfer, PRT_OT_bake_cancel, PRT_OT_apply_lighting, PRT_OT_clear_transfer,
           PRT_OT_select_stale, PRT_OT_bake_stale, PRT_OT_bake_preset, PRT_OT_preview_lighting)
