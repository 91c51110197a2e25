# SPDX-License-Identifier: GPL-3.0-or-later
"""The errors a user can fix. Each carries a message that names the thing and says what to do; whatever raised it
changed nothing. Operators catch :class:`PRTError` (every kind below) and report its message.

- :class:`WorldError`: the world or the stored lighting cannot be converted, stored or keyed (a world without
  output, a missing HDRI, a time key without a file, a node group squatting the lighting group's name, an order
  out of range).
- :class:`BakeError`: a bake cannot run, or a baked mesh cannot be read (nothing selected, shared or edited meshes,
  damaged bake data).
- :class:`ShadingError`: PRT materials cannot be set up on an object.
"""


class PRTError(Exception):
    """Base of the add-on's user-facing errors: the message says what to do; nothing was changed."""


class WorldError(PRTError):
    """A world or lighting the add-on cannot convert or store, with a message for the user."""


class BakeError(PRTError):
    """A bake that cannot run, with a message telling the user what to do. Nothing was changed."""


class ShadingError(PRTError):
    """PRT shading that cannot be set up, with a message for the user."""


__all__ = ["PRTError", "WorldError", "BakeError", "ShadingError"]
