# SPDX-License-Identifier: GPL-3.0-or-later
"""What a bake leaves on a mesh: the vertex store (``vertex_store``: color attributes and metadata), the light-map
store (``texel_store``) over the light-map images (``images``, packed by ``exr`` and ``png``).

Imports only the leaves.
"""
