# SPDX-License-Identifier: GPL-3.0-or-later
"""Showing a bake: the PRT materials (``material``), glossy, relighting on the CPU (``relight``), whether a bake is out
of date (``stale``), the renderer budget (``budget``) and the live updates (``live``).

Imports ``bake.scene``, ``bake.lighting``, ``bake.store`` and the leaves; never ``bake.transfer``.
"""
