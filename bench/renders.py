"""Render a scene into a numpy array (the demo's and the benches' one way to look at a render)."""

import os
import tempfile
import time

import numpy as np


def render_to_array(bpy, scene, width, height):
    """Render ``scene`` with its engine and settings as they are, at ``width`` x ``height``, through a temporary
    32-bit OpenEXR: (linear RGBA (H, W, 4) float32, bottom row first as Blender stores it, seconds)."""
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.film_transparent = True
    r.image_settings.file_format = 'OPEN_EXR'
    r.image_settings.color_depth = '32'
    scene.view_settings.view_transform = 'Standard'
    fd, path = tempfile.mkstemp(suffix=".exr", prefix="prt_render_")
    os.close(fd)
    r.filepath = path
    try:
        t0 = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        seconds = time.perf_counter() - t0
        img = bpy.data.images.load(path)
        px = np.empty(width * height * 4, np.float32)
        img.pixels.foreach_get(px)
        bpy.data.images.remove(img)
    finally:
        os.remove(path)
    return px.reshape(height, width, 4), seconds
