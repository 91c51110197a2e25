# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's rules written once: limits, enum items, names and storage keys, and the small checks built on them.

``ui/``, ``operators/`` and the rest of ``bake/`` read these; nothing here imports bpy or another module of the
add-on, so every layer can use it.
"""

MAX_ORDER = 16                 # SH orders the whole pipeline supports (the sh core itself goes far beyond)
DEFAULT_ORDER = 3
AUTO_ORDER = 0                 # an order field set to 0: choose automatically under the error budget
DEFAULT_BUDGET = 2.0           # percent, Auto Order
DEFAULT_SAMPLES = 256          # rays per vertex (at most, adaptive): the API's default, and auto_samples' but one
DENOISED_SHADOWED_SAMPLES = 128    # automatic samples of a Shadowed bake with Denoise (auto_samples)
DENOISED_TEXEL_SAMPLES = 128   # automatic samples per light-map texel with Denoise, any mode with rays (auto_samples)
AUTO_SAMPLES = 0               # a samples field set to 0: the automatic count for the bake's mode (auto_samples)
DEFAULT_BOUNCES = 2            # Interreflected bounces when they are set by hand
AUTO_BOUNCES = -1              # a bounces field set to -1: bounce until the light still to come is under the budget
MAX_AUTO_BOUNCES = 32          # the most automatic bounces (a closed white room of albedo 0.8 needs about 18)


def auto_samples(mode, denoise, texels=False):
    """The automatic rays per vertex (at most, adaptive) of a bake of ``mode``, or per light-map texel with
    ``texels``: with Denoise 128 for a Shadowed bake (DENOISED_SHADOWED_SAMPLES) and for texels in any mode
    (DENOISED_TEXEL_SAMPLES), else DEFAULT_SAMPLES. Measured against Cycles: the shadowed scan of 35k vertices
    (bench_scan) is within 0.1 point at 128 + Denoise of 256 + Denoise (1.73% / 1.67%) in half the time; with bounced
    light (Interreflected) 128 leave the vertex-baked room's walls 1-3 points and its coarse furniture up to 8
    points worse than 256, while the light-mapped room (bench_room, Target Auto) keeps its error at every key
    (3.9 / 3.4 / 3.1 / 2.3% against 3.8 / 3.4 / 3.1 / 2.3%, its dim surfaces 0.5-1.5 points worse) in 0.53x the
    time; without Denoise 128 rays are 0.3 points worse on the scan (2.14% / 1.82%)."""
    if denoise and (mode == 'SHADOWED' or texels):
        return DENOISED_TEXEL_SAMPLES if texels else DENOISED_SHADOWED_SAMPLES
    return DEFAULT_SAMPLES


# Eevee's limits per material, measured on this machine's GL (Mesa llvmpipe; common desktop drivers report the same
# samplers, some platforms 16), and the share of them a PRT material may take whatever the scene's render engine is
# (Material Preview is always Eevee). Over a limit Eevee fails to link the shader and draws the object magenta.
EEVEE_MAX_MESH_ATTRIBUTES = 14  # "Material ... uses too many attributes" beyond; UV maps count
EEVEE_MAX_SAMPLERS = 32         # gpu.capabilities.max_textures_frag_get(); Eevee's own passes take some
PRT_MAX_ATTRIBUTES = 12         # PRT's share of the 14: two left for the user's material (a UV map, a color attribute)
PRT_MAX_SAMPLERS = 2            # PRT's share of the samplers: a light-map atlas, a glossy prefiltered image
EEVEE_ENGINES = frozenset({'BLENDER_EEVEE', 'BLENDER_EEVEE_NEXT'})     # 'BLENDER_EEVEE_NEXT' in 4.2-4.5
# The highest transfer order whose PRT material Cycles renders (its SVM shader stack holds 255 values), per
# channels, for 0, 1, 2, ... split suns, with the glossy lobe that Set Up adds to a Principled BSDF at its largest:
# tools/renderer_limits.py --checker --glossy, the smaller of bpy 5.0.1 and 4.2.23 (order 9 fails for scalar transfer
# on 5.0.1 even diffuse-only, and for RGB with the glossy lobe; 4.2.23 holds scalar 11).
CYCLES_MAX_ORDER = {1: (8, 8, 8, 8, 8), 3: (8, 8, 8, 8, 8)}

LIGHTING_GROUP_NAME = "PRT Lighting"
LIGHT_MAP_UV = "PRT UV"              # the UV map the add-on makes for a light map (bake.scene.uvmaps)
# On the PRT copies Set Up makes of the user's materials: the original material, and the layout the copy reads.
MATERIAL_ORIGINAL_KEY = "prt_original"
MATERIAL_LAYOUT_KEY = "prt_layout"

# Scene storage of the lighting (custom properties of the Scene): one versioned record (bake.lighting.lighting.record);
# the loose keys of files written before it are still read.
LIGHTING_KEY = "prt_lighting"
RAW_KEY = "prt_lighting_raw"
ORDER_KEY = "prt_lighting_order"
SUNS_KEY = "prt_suns"
SUN_GRADIENTS_KEY = "sun_gradients"   # a light map's metadata: light columns with gradients (bake.transfer.sungrad)
SUN_GRADIENT_VALUES_KEY = "sun_gradient_values"   # ... and values per column: absent in older bakes, which have 4
SUN_GRADIENT_VALUES = 9               # per column: b1 tangential (3), b1 . n, the tangent-plane quadratic (5)


def sun_gradient_values(meta):
    """Values per light column of a light map's sun gradients (``bake.transfer.sungrad``; 4 before the quadratic)."""
    return int(meta.get(SUN_GRADIENT_VALUES_KEY, 4))

AUTO_KEY = "prt_auto"

BAKE_MODES = (
    ('UNSHADOWED', "Unshadowed", "Light from every direction above the surface, no shadows (fast: no rays)"),
    ('SHADOWED', "Shadowed", "Shadows from every visible mesh (rays are cast)"),
    ('INTERREFLECTED', "Interreflected", "Shadows plus light bounced between the surfaces, colored by the "
     "materials' base color"),
)
MODES = tuple(item[0] for item in BAKE_MODES)
MODE_LABELS = {item[0]: item[1] for item in BAKE_MODES}

TEXELS_PER_VERTEX = 4           # Auto target: texels for objects with fewer than one vertex per this many texels
BAKE_TARGETS = (
    ('VERTICES', "Vertices", "Color attributes per vertex: shadows as fine as the mesh"),
    ('TEXELS', "Texels", "Float images over a UV map (a light map): shadows as fine as the texels, on low-poly "
     "meshes too"),
    ('AUTO', "Auto", f"Per object: texels for objects with a UV map and fewer than one vertex per {TEXELS_PER_VERTEX} "
     "texels (vertices more than two texels apart), vertices otherwise; the report says why"),
)
TARGETS = tuple(item[0] for item in BAKE_TARGETS)
DEFAULT_RESOLUTION = 512          # light-map size (square)
RESOLUTION_DESCRIPTION = ("Light-map size in texels (square). About two texels per smallest shadow detail; 512 "
                          "suits most objects")
AUTO_MAX_TEXELS = 2048 * 2048   # Auto target: an object whose light map would hold more texels bakes to vertices
DEFAULT_TEXEL_DENSITY = 20.0      # light maps: texels per metre (5 cm texels; a 5 m floor 106 x 106, a 1 m box 76 x 76)
DENSITY_DESCRIPTION = ("Light maps: when above 0, each object's resolution gives this many texels per metre of its "
                       "surface (even density across objects) instead of Resolution; 0: Resolution for every object")
UV_MAP_DESCRIPTION = "The UV map the light map covers (empty: the render-active one)"

# An operator argument a caller sets implies these of its other arguments unless the caller sets them too
# (``props.seed_operator``): an explicit order is a fixed order, an explicit resolution is no texel density.
IMPLIED_SETTINGS = {"order": (("auto_order", False),), "resolution": (("texel_density", 0.0),)}

INTERPOLATIONS = (
    ('LINEAR', "Linear", "Blend the lighting evenly from one key to the next (default)"),
    ('BEZIER', "Bezier", "Ease in and out between keys"),
    ('CONSTANT', "Constant", "Hold each key's lighting until the next key"),
)


def mode_channels(mode):
    """Transfer channels of a bake mode: 3 (RGB) for Interreflected, else 1."""
    return 3 if mode == 'INTERREFLECTED' else 1


def eevee_attribute_count(order, channels, suns=0, emission=False):
    """Color attributes a bake stores, four values each: ceil((channels * (order**2 + suns) + 3 emission) / 4)
    (each split sun adds ``channels`` values after the SH transfer; an interreflected bake of a scene where
    something emits light adds the emitted lighting's RGB after those). Eevee reads at most
    ``EEVEE_MAX_MESH_ATTRIBUTES`` per material."""
    return -(-(int(channels) * (int(order) ** 2 + int(suns)) + (3 if emission else 0)) // 4)


def fits_attributes(order, channels, suns=0, emission=False):
    """True when a vertex bake's transfer fits PRT's share of Eevee's attributes (``PRT_MAX_ATTRIBUTES``): Set Up
    reads it in the material; otherwise the material reads the CPU's relit ``prt_lighting`` (the relit layout)."""
    return eevee_attribute_count(order, channels, suns, emission) <= PRT_MAX_ATTRIBUTES


def eevee_max_order(channels, suns=0, emission=False):
    """The highest order whose transfer Set Up reads in the material (``fits_attributes``: scalar 6, RGB 4 without
    suns); above it the material reads the relit attribute."""
    n = 1
    while n < MAX_ORDER and fits_attributes(n + 1, channels, suns, emission):
        n += 1
    return n


def cycles_max_order(channels, suns=0):
    """The highest order whose PRT material fits Cycles' SVM shader stack (beyond it Cycles logs "out of SVM stack
    space" and renders the material black): ``CYCLES_MAX_ORDER`` (the last measured sun count stands for more)."""
    table = CYCLES_MAX_ORDER[3 if int(channels) == 3 else 1]
    return table[min(max(int(suns), 0), len(table) - 1)]


def is_eevee(engine):
    return engine in EEVEE_ENGINES


def renderer_max_order(engine, channels, suns=0, emission=False):
    """The highest transfer order Set Up's PRT materials render at, in Eevee (Material Preview) and Cycles alike
    (one rule whatever the scene's ``engine``): Cycles' shader stack, which light maps' atlas materials meet (vertex
    bakes past Eevee's attributes are relit and render at any order); None for engines that do not show PRT
    materials (Workbench)."""
    if is_eevee(engine) or engine == 'CYCLES':
        return cycles_max_order(channels, suns)
    return None


def renderer_limit_name(engine):
    """What bounds the order in ``engine``, for messages."""
    return "Cycles' shader stack"


def _kind(order, channels, suns, emission=False):
    kind = "RGB" if channels == 3 else "scalar"
    with_suns = (f" with {suns} split sun{'s' if suns != 1 else ''}" if suns else "") + \
        (" with emission" if emission else "")
    return f"{kind} transfer{with_suns}", f"Order {order} {kind} transfer{with_suns}"


def eevee_note(order, channels, suns=0, emission=False):
    """None when a vertex bake of this order, channels, split suns and emission is read in the material (it fits
    ``PRT_MAX_ATTRIBUTES``), else the sentence saying it is shaded from the relit attribute instead."""
    count = eevee_attribute_count(order, channels, suns, emission)
    if count <= PRT_MAX_ATTRIBUTES:
        return None
    _kind_text, what = _kind(order, channels, suns, emission)
    return (f"{what} needs {count} attributes, more than the {PRT_MAX_ATTRIBUTES} of Eevee's "
            f"{EEVEE_MAX_MESH_ATTRIBUTES} a PRT material takes: Set Up shades it from 'prt_lighting', relit on the "
            "CPU whenever the lighting, its rotation or the frame changes")


def cycles_note(order, channels, suns=0):
    """None when the PRT material of this bake fits Cycles' shader stack, else the sentence saying it renders black
    in Cycles and what fits."""
    top = cycles_max_order(channels, suns)
    if int(order) <= top:
        return None
    kind, what = _kind(order, channels, suns)
    return (f"{what} makes a material too big for Cycles' shader stack: Cycles renders it black (\"out of SVM stack "
            f"space\"; Apply Lighting works at any order). Cycles renders {kind} up to order {top}")


def render_notes(engine, order, channels, suns=0, emission=False):
    """The sentences saying which renderers cannot show a bake of this order; empty when Set Up's materials render
    it in Eevee and Cycles (vertex bakes past Eevee's attributes are relit: ``eevee_note``)."""
    note = cycles_note(order, channels, suns)
    return [note] if note else []


def edited_since_bake(name, meta, vertex_count):
    """None when a mesh of ``vertex_count`` vertices still matches its bake metadata, else the message saying it
    was edited since the bake and to bake it again."""
    baked = int(meta.get("vertex_count", -1))
    if baked == int(vertex_count):
        return None
    return f"'{name}' was edited since the bake ({baked} -> {int(vertex_count)} vertices): bake it again"


def read_record(id_data, key, layout, int_keys):
    """The versioned record ``id_data[key]`` as a plain dict with ``int_keys`` as ints, or None when it is missing,
    of another layout (``layout``: one name, or a tuple of the names read), or damaged (a hand-edited or broken record counts as none: the user is told to bake again)."""
    meta = id_data.get(key)
    if meta is None or not hasattr(meta, "to_dict"):
        return None
    meta = meta.to_dict()
    if meta.get("layout") not in ((layout,) if isinstance(layout, str) else tuple(layout)):
        return None
    try:
        for k in int_keys:
            meta[k] = int(meta[k])
    except (KeyError, TypeError, ValueError):
        return None
    return meta
