# SPDX-License-Identifier: GPL-3.0-or-later
"""What a bake is asked to do (:class:`BakeSettings`, with its limits) and the error it raises (:class:`BakeError`).

The leaf of the engine: every other bake module may import it; it imports only ``bake.errors`` (where BakeError
lives, under the add-on's base error) and ``bake.schema`` (the limits).
"""

from .. import schema
from ..errors import BakeError  # noqa: F401
from ..schema import AUTO_ORDER, MAX_ORDER  # noqa: F401  (AUTO_ORDER, 0: choose the order under the error budget)

MODES = schema.MODES
AUTO_SAMPLES = schema.AUTO_SAMPLES    # BakeSettings.samples: the mode's automatic count (schema.auto_samples)
AUTO_BOUNCES = schema.AUTO_BOUNCES    # BakeSettings.bounces: until the rest is under the budget (bounce.Settle)
SHADOW_AWARE_ORDER = 8        # SHADOWED / INTERREFLECTED AUTO bakes at this order, then keep what they need
FIRST_BATCH = 32              # adaptive sampling: rays of the first batch (then doubling)
DEFAULT_TOLERANCE = 0.02      # adaptive sampling: stop when |T_2N - T_N| < tolerance x |T_unshadowed| twice
BACKENDS = ('AUTO', 'GEOMETRY_NODES', 'BVH', 'EMBREE')   # BakeSettings.backend: how rays are cast (raycast.make_backend)
DEFAULT_BACKEND = 'AUTO'
CHUNK_RAYS = 1 << 16          # rays per step (a step takes ~0.07 s; 2^17 and 2^18 cast no faster, bench_bake)


class BakeSettings:
    """What to bake.

    - ``order``: SH order, or ``AUTO_ORDER`` (0): the lowest order whose predicted irradiance truncation error for the
      scene's lighting (or the worst daytime key) is under ``error_budget`` percent (``bake.lighting.auto.bake_order``); for
      SHADOWED and INTERREFLECTED, the rays are cast once at ``SHADOW_AWARE_ORDER`` and the order is raised until the baked transfer's
      own truncation error (with the lighting, against the order-8 bake) is under the budget too.
    - ``samples``: rays per vertex (the maximum with ``adaptive``), or ``AUTO_SAMPLES`` (0): the count for the mode
      (``schema.auto_samples``: 128 for SHADOWED with ``denoise``, else 256), set by :meth:`resolve_samples`.
    - ``texel_samples``: rays per light-map texel (the maximum with ``adaptive``); None: ``samples``. Automatic
      samples set it to ``schema.auto_samples(..., texels=True)`` (128 with ``denoise``) unless given.
    - ``adaptive`` (default True): rays are cast in batches along each vertex's Sobol sequence (``first_batch``
      rays, then doubling up to ``samples``); a vertex stops when none of its first batch's rays hit anything (with
      the control variate its transfer is then exactly the analytic one) or when its transfer changed by less than
      ``tolerance`` x the norm of the unshadowed transfer between two batches. False: every vertex casts ``samples``.
    - ``auto_mode``: objects that are convex and isolated (``bake.transfer.convex.needs_no_rays``) get the unshadowed transfer
      without rays (it is exactly their shadowed and interreflected transfer).
    - ``sun``: also bake the visibility of the scene's split suns (``lighting.scene_suns``), one ray per vertex
      and sun, stored after the SH transfer (module docstring).
    - ``backend``: how rays are cast (:data:`BACKENDS`): 'AUTO' (Embree on every core where the bundled embreex
      wheel imports; else Geometry Nodes Raycast on every core, and the single-core BVHTree loop, with a warning, if
      that fails), 'EMBREE' or 'GEOMETRY_NODES' (an error if it fails) or 'BVH' (the loop alone). They give the
      same hits (ties aside).
    - ``denoise``: filter the Monte Carlo part of each vertex's or texel's shadowed transfer, and what the bounces
      gather (INTERREFLECTED), over its neighbours (mesh edges; a light map's grid neighbours on the same surface),
      by what its estimated noise explains (``bake.transfer.denoise``; the panel's default, off in this API).
    - ``bounces`` (INTERREFLECTED): light bounces between the surfaces, or ``AUTO_BOUNCES`` (-1): bounce until the
      light still to come is estimated under ``error_budget`` percent of the transfer (``bake.transfer.bounce.Settle``), at
      most ``schema.MAX_AUTO_BOUNCES``; the bake then sets it to the count that ran.
    - ``mode``, ``seed``, ``chunk_rays`` (rays per step).
    """

    def __init__(self, order=3, samples=256, mode='SHADOWED', bounces=2, seed=0, chunk_rays=CHUNK_RAYS,
                 adaptive=True, tolerance=DEFAULT_TOLERANCE, first_batch=FIRST_BATCH, error_budget=2.0,
                 auto_mode=False, sun=True, backend=DEFAULT_BACKEND, denoise=False, texel_samples=None):
        self.order = int(order)
        self.samples = int(samples)
        self.texel_samples = None if texel_samples is None else int(texel_samples)
        self.mode = str(mode)
        self.bounces = int(bounces)
        self.seed = int(seed)
        self.chunk_rays = int(chunk_rays)
        self.adaptive = bool(adaptive)
        self.tolerance = float(tolerance)
        self.first_batch = int(first_batch)
        self.error_budget = float(error_budget)
        self.auto_mode = bool(auto_mode)
        self.sun = bool(sun)
        self.backend = str(backend)
        self.denoise = bool(denoise)

    def validate(self):
        if not (1 <= self.order <= MAX_ORDER or self.order == AUTO_ORDER):
            raise BakeError(f"Order {self.order} is out of range: use 1 to {MAX_ORDER} (or 0 for automatic)")
        if self.mode not in MODES:
            raise BakeError(f"Unknown mode {self.mode!r}: use one of {', '.join(MODES)}")
        if self.samples < 0 or (self.samples < 1 and self.samples != AUTO_SAMPLES and self.mode != 'UNSHADOWED'):
            raise BakeError("Samples must be at least 1 (or 0 for automatic)")
        if self.texel_samples is not None and self.texel_samples < 1:
            raise BakeError("Texel samples must be at least 1 (or None: the samples)")
        if self.bounces < 0 and self.bounces != AUTO_BOUNCES:
            raise BakeError(f"Bounces must be 0 or more (or {AUTO_BOUNCES} for automatic)")
        if (self.order == AUTO_ORDER or self.bounces == AUTO_BOUNCES) and not self.error_budget > 0:
            raise BakeError("The error budget must be above 0%")
        if self.backend not in BACKENDS:
            raise BakeError(f"Unknown ray backend {self.backend!r}: use one of {', '.join(BACKENDS)}")
        if self.first_batch < 1 or self.first_batch & (self.first_batch - 1):
            raise BakeError("The first batch of an adaptive bake must be a power of two")
        return self

    def resolve_samples(self):
        """Replace ``AUTO_SAMPLES`` by the mode's automatic counts (per vertex, and per texel unless
        ``texel_samples`` is set); True when it did."""
        if self.samples != AUTO_SAMPLES:
            return False
        self.samples = schema.auto_samples(self.mode, self.denoise)
        if self.texel_samples is None:
            self.texel_samples = schema.auto_samples(self.mode, self.denoise, texels=True)
        return True

    def samples_of(self, kind):
        """Rays per element (at most, adaptive) of sample kind ``kind`` ('VERTEX' or 'TEXEL')."""
        return self.texel_samples if kind == 'TEXEL' and self.texel_samples is not None else self.samples

    @property
    def channels(self):
        return 3 if self.mode == 'INTERREFLECTED' else 1
