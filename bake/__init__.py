# SPDX-License-Identifier: GPL-3.0-or-later
"""The Blender layer: scene -> arrays, ray casting, transfer, reading the world.

Modules here import bpy and the pure math in ``..sh``; they hold no operators or UI.
"""
