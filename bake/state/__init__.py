# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's data (``props``: ``scene.prt``) and the read-only status the panels draw (``status``).

The top stage: may import every other.
"""
