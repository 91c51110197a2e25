# SPDX-License-Identifier: GPL-3.0-or-later
"""The scene's lighting: the world (``world``), the lighting record (``lighting``) and the shared lighting group
(``nodes``), daytime, the automatic order and conversions (``auto``), prefiltered environment images (``envmap``).

Imports ``bake.scene`` (the lamps), the leaves and ``sh``.
"""
