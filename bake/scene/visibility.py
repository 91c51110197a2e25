# SPDX-License-Identifier: GPL-3.0-or-later
"""Which objects cast shadows and reflect light in the bake, following Cycles' render visibility.

- An object hidden from render (its own ``hide_render``, or every view-layer path to it runs through an excluded
  or render-disabled collection) takes no part: no shadow, no bounced light.
- Shadow ray visibility off (``visible_shadow``): no shadow and no bounced light either (the bake casts one kind of
  ray for both).
- Diffuse ray visibility off (``visible_diffuse``): the object still casts shadows but reflects nothing
  (zero bounce albedo).
- Holdout objects and objects invisible to the camera (``is_holdout``, ``visible_camera``) only change what the
  camera sees, so they cast shadows and reflect light as usual.
- Viewport-only hiding (``hide_set``, the eye) does not matter, as in a render; an object disabled in viewports
  (``hide_viewport``, the monitor) is not evaluated by the view layer, so it is left out with a warning.
- Selected objects (the receivers) always take part: their own geometry shadows them.
"""


def render_enabled_objects(view_layer):
    """Names of the objects reachable through collections that are neither excluded nor hidden from render."""
    names = set()
    stack = [view_layer.layer_collection]
    while stack:
        lc = stack.pop()
        if lc.exclude or lc.collection.hide_render:
            continue
        names.update(ob.name for ob in lc.collection.objects)
        stack.extend(lc.children)
    return names


def casts_shadow(ob):
    """The object's own flags let it cast shadows in a render."""
    return not ob.hide_render and getattr(ob, "visible_shadow", True)


def reflects_light(ob):
    """Diffuse rays see the object (its bounce albedo counts)."""
    return getattr(ob, "visible_diffuse", True)


def occluder_objects(view_layer, warnings=None):
    """The mesh objects of the view layer that cast shadows and reflect light in a render; objects disabled in
    viewports are left out and named in ``warnings`` (a list) when given."""
    enabled = render_enabled_objects(view_layer)
    out = []
    for ob in view_layer.objects:
        if ob.type != 'MESH' or ob.name not in enabled or not casts_shadow(ob):
            continue
        if ob.hide_viewport:
            if warnings is not None:
                warnings.append(f"'{ob.name}' is disabled in viewports, so the bake cannot evaluate it and it casts "
                                "no shadow: enable it in viewports (the monitor icon) to include it")
            continue
        out.append(ob)
    return out


def instance_takes_part(inst):
    """A depsgraph instance casts shadows: its instancer is rendered and the instanced object casts shadows."""
    parent = inst.parent
    if parent is not None and parent.original.hide_render:
        return False
    return casts_shadow(inst.object)
