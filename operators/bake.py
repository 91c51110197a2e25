# SPDX-License-Identifier: GPL-3.0-or-later
"""Transfer operators: bake (modal with progress, or run to the end), apply lighting, clear."""

import time

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..bake import daytime, lighting, lightmap, targets, transfer
from ..bake import plan as bakeplan
from ..bake.errors import BakeError, PRTError


def _selected_meshes(context):
    return [ob for ob in context.selected_objects if ob.type == 'MESH']


def _baked(context):
    return [ob for ob in _selected_meshes(context) if transfer.is_baked(ob.data) or lightmap.is_baked(ob.data)]


def _poll_selection(cls, context, need_baked=False):
    if context.scene is None or context.view_layer is None:
        return False
    if not context.selected_objects:
        cls.poll_message_set("Nothing is selected: select the mesh objects")
        return False
    if not _selected_meshes(context):
        cls.poll_message_set("No mesh object is selected")
        return False
    if need_baked and not _baked(context):
        cls.poll_message_set("No selected object has a PRT bake: run Bake Transfer first")
        return False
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
    if result.rays:
        how = f" (adaptive, max {s.samples})" if s.adaptive else ""
        parts.append(f"{result.rays_per_vertex:.1f} rays/vertex{how}")
    if len(result.sun_directions):
        parts.append(f"{len(result.sun_directions)} sun visibilit{'ies' if len(result.sun_directions) > 1 else 'y'}")
    if result.no_ray_objects:
        parts.append(f"no rays for {', '.join(result.no_ray_objects)} (convex, isolated)")
    rate = f", {result.rays_per_second / 1e6:.2f} M rays/s" if result.rays else ""
    extra = ("; " + "; ".join(parts)) if parts else ""
    return (f"Baked {s.mode.lower()} order-{s.order} transfer of {n} object{'s' if n != 1 else ''} in "
            f"{result.seconds:.1f} s ({result.rays:,} rays{rate}){extra}")


class PRT_OT_bake_transfer(bpy.types.Operator):
    """Bake SH transfer (shadowing and interreflections) of the selected mesh objects into color attributes"""
    bl_idname = "prt.bake_transfer"
    bl_label = "Bake Transfer"
    bl_options = {'REGISTER', 'UNDO'}

    order: IntProperty(name="Order", description="SH order n: bands 0..n-1, n*n coefficients per channel (0 = "
                       "automatic: the lowest order whose predicted irradiance error for the scene's lighting, or "
                       "its worst daytime key, is under the error budget). Eevee shades scalar transfer up to order "
                       "7 and RGB (interreflected) up to order 4",
                       default=3, min=0, max=transfer.MAX_ORDER, soft_max=8)
    error_budget: FloatProperty(name="Error Budget", description="Automatic order: largest predicted truncation "
                                "error (relative RMS of the unshadowed irradiance's luminance, percent)",
                                default=2.0, min=0.01, soft_max=10.0, subtype='PERCENTAGE')
    samples: IntProperty(name="Samples", description="Rays per vertex (the maximum with Adaptive; a power of two is "
                         "best)", default=256, min=1, soft_max=4096)
    adaptive: BoolProperty(name="Adaptive", description="Cast rays in doubling batches (32, 64, ...) and stop per "
                           "vertex once nothing was hit or the transfer has converged", default=True)
    auto_mode: BoolProperty(name="Skip Unshadowed Objects", description="Convex objects that see no other "
                            "geometry get their exact unshadowed transfer without casting rays", default=False)
    mode: EnumProperty(name="Mode", default='SHADOWED',
                       description="What the transfer captures: shadows, and light bounced between surfaces", items=(
        ('UNSHADOWED', "Unshadowed", "Clamped cosine only, no rays (fast, no shadows)"),
        ('SHADOWED', "Shadowed", "Visibility from ray casting: shadows from every visible mesh"),
        ('INTERREFLECTED', "Interreflected", "Shadows plus light bounced by the surfaces (RGB, colored by the "
         "materials' base color)"),
    ))
    bounces: IntProperty(name="Bounces", description="Indirect bounces (Interreflected mode)", default=2, min=0,
                         soft_max=8)
    target: EnumProperty(name="Target", default='VERTICES', description="Where the transfer is stored", items=(
        ('VERTICES', "Vertices", "Color attributes per vertex: shadows as fine as the mesh"),
        ('TEXELS', "Texels", "Float images over a UV map (a light map): shadows as fine as the texels, on low-poly "
         "meshes too (Unshadowed and Shadowed)"),
        ('AUTO', "Auto", "Per object: texels for low-poly objects with a UV map (fewer than one vertex per 64 "
         "texels), vertices otherwise; the report says why"),
    ))
    resolution: IntProperty(name="Resolution", description="Light-map size in texels (square). About two texels "
                            "per smallest shadow detail; 512 suits most objects", default=512,
                            soft_min=16, soft_max=4096)
    uv_map: StringProperty(name="UV Map", description="The UV map the light map covers (empty: the render-active "
                           "one)", default="")

    _timer = None
    _job = None

    @classmethod
    def poll(cls, context):
        if BakeJob.current is not None:
            cls.poll_message_set("A bake is running: press Esc to cancel it")
            return False
        return _poll_selection(cls, context)

    def _settings(self):
        return transfer.BakeSettings(order=self.order, samples=self.samples, mode=self.mode, bounces=self.bounces,
                                     adaptive=self.adaptive, error_budget=self.error_budget,
                                     auto_mode=self.auto_mode)

    def _steps(self, context, objects):
        if self.target == 'TEXELS':
            return lightmap.bake_steps(context, objects, self._settings(), self.resolution, self.uv_map)
        if self.target == 'AUTO':
            return targets.bake_steps(context, objects, self._settings(), self.resolution, self.uv_map)
        settings = self._settings()
        return transfer.bake_steps(context, objects, settings, plan=bakeplan.build_plan(context.scene, settings))

    def _finish(self, result):
        for w in result.warnings:
            self.report({'WARNING'}, w)
        self.report({'INFO'}, finish_message(result))
        lightmap.drop_replaced(result)
        for line in lightmap.report_lines(result):
            self.report({'INFO'}, line)
        return {'FINISHED'}

    def execute(self, context):
        objects = _selected_meshes(context)
        last = [0.0]

        def progress(fraction, message, rays):
            now = time.perf_counter()
            if now - last[0] >= 1.0 or fraction >= 1.0:
                last[0] = now
                print(f"PRT bake: {fraction * 100:5.1f}% {message} ({rays:,} rays)")

        try:
            result = transfer.run(self._steps(context, objects), progress)
        except PRTError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        return self._finish(result)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            objects = _selected_meshes(context)
            self._job = BakeJob(context, objects, self._settings(), self._steps(context, objects))
        except PRTError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.02, window=context.window)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _cleanup(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' or job.cancel_requested:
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
            return self._finish(result)
        context.window_manager.progress_update(int(1000 * job.fraction))
        if context.workspace is not None:
            context.workspace.status_text_set(f"PRT bake {job.status}  (Esc to cancel)")
        return {'RUNNING_MODAL'}


class BakeJob:
    """A running bake: advances ``transfer.bake_steps`` one step at a time and mirrors its progress in
    ``window_manager.prt_progress`` / ``prt_progress_text`` (drawn by the Bake panel). The modal operator drives it;
    tests drive it directly (timers never fire headless). Only one job runs at a time (``BakeJob.current``).
    """

    current = None

    def __init__(self, context, objects, settings, steps=None):
        if BakeJob.current is not None:
            raise BakeError("A bake is already running: press Esc to cancel it")
        self._steps = transfer.bake_steps(context, objects, settings) if steps is None else steps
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
            cls.poll_message_set("No bake is running")
            return False
        return True

    def execute(self, context):
        BakeJob.current.cancel_requested = True
        return {'FINISHED'}


class PRT_OT_apply_lighting(bpy.types.Operator):
    """Write the selected baked objects' lighting under the scene's SH lighting into the "prt_lighting" attribute"""
    bl_idname = "prt.apply_lighting"
    bl_label = "Apply Lighting"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if not _poll_selection(cls, context, need_baked=True):
            return False
        if lighting.lighting_order(context.scene) == 0 and not daytime.is_animated():
            cls.poll_message_set("The scene has no SH lighting: run Convert World first")
            return False
        return True

    @staticmethod
    def lighting_coefficients(context):
        """The SH radiance (m*m, 3) to apply (the one place to change for animated lighting), or None."""
        return daytime.current_lighting(context.scene)   # keyframed (daytime) lighting at the current frame

    @staticmethod
    def sun_fluxes(context, baked_dirs, tol_degrees=0.5):
        """The fluxes (suns, 3) of the scene's split suns matching the baked sun directions, or None."""
        scene = context.scene
        suns = lighting.scene_suns(scene)
        if len(suns) != len(baked_dirs):
            return None
        out = []
        for d0, (d, f) in zip(baked_dirs, suns):
            if float(np.dot(d0, d / np.linalg.norm(d))) < np.cos(np.radians(tol_degrees)):
                return None
            out.append(f)
        if daytime.is_animated():
            # Daytime keys: each key's sun shines at its own key and fades to the next (keyframed fluxes).
            return daytime.suns_at(scene.frame_current + scene.frame_subframe, len(suns))
        return np.array(out)

    def execute(self, context):
        coeffs = self.lighting_coefficients(context)
        if coeffs is None:
            self.report({'ERROR'}, "The scene has no SH lighting: run Convert World first")
            return {'CANCELLED'}
        todo, errors = [], []
        for ob in _baked(context):
            me = ob.data
            store = lightmap if lightmap.is_baked(me) else transfer
            try:
                T, meta = store.read_transfer(me)
                if store is transfer and int(meta.get("vertex_count", -1)) != len(me.vertices):
                    raise BakeError(f"'{ob.name}' was edited since its bake ({meta.get('vertex_count')} -> "
                                    f"{len(me.vertices)} vertices): bake it again")
            except PRTError as ex:
                errors.append(str(ex))
                continue
            todo.append((ob, me, T, meta, store))
        if errors:                  # check everything first: a refusal writes nothing
            for e in errors:
                self.report({'ERROR'}, e)
            return {'CANCELLED'}
        done = 0
        for ob, me, T, meta, store in todo:
            if int(meta["order"]) != int(round(coeffs.shape[0] ** 0.5)):
                self.report({'WARNING'}, f"'{ob.name}': bake order {meta['order']}, lighting order "
                            f"{int(round(coeffs.shape[0] ** 0.5))}: using the common bands")
            sun_t, sun_dirs = store.read_sun_transfer(me)
            fluxes = None
            if len(sun_dirs):
                fluxes = self.sun_fluxes(context, sun_dirs)
                if fluxes is None:
                    self.report({'WARNING'}, f"'{ob.name}': baked with {len(sun_dirs)} sun(s) the scene's lighting "
                                "does not have (in those directions): sun left out, bake again")
            rgb = transfer.vertex_lighting(T, meta, coeffs, sun_t, fluxes)
            if store is lightmap:
                lightmap.write_lighting(ob, meta, rgb)
            else:
                transfer.write_lighting(me, rgb)
            done += 1
        if not done:
            return {'CANCELLED'}
        self.report({'INFO'}, f"Applied lighting to {done} object{'s' if done != 1 else ''}")
        return {'FINISHED'}


class PRT_OT_clear_transfer(bpy.types.Operator):
    """Remove the PRT transfer attributes and bake metadata from the selected objects"""
    bl_idname = "prt.clear_transfer"
    bl_label = "Clear Transfer"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _poll_selection(cls, context, need_baked=True)

    def execute(self, context):
        n = 0
        for ob in _baked(context):
            lightmap.clear(ob.data)
            transfer.clear_transfer(ob.data)
            ob.data.update()
            n += 1
        self.report({'INFO'}, f"Cleared the transfer of {n} object{'s' if n != 1 else ''}")
        return {'FINISHED'}


classes = (PRT_OT_bake_transfer, PRT_OT_bake_cancel, PRT_OT_apply_lighting, PRT_OT_clear_transfer)
