# SPDX-License-Identifier: GPL-3.0-or-later
"""Building large node trees at a speed that does not fall with their size.

Blender updates the whole tree after each change made through its API (``nodes.new``, a link, a location, an
operation, a default value: about 0.4-0.9 ms once a tree holds 1,000 nodes, measured on 4.2 and 5.0), and
``nodes.new`` names a node by trying "Vector Math", "Vector Math.001", ".002", ... against every node of the
tree (3.6 ms per node at 1,000 Vector Math nodes against 1.0 ms for a kind with none). An order-8 light map's groups
hold about 1,000 nodes each, so building them cost O(n^2): seconds per group.

:func:`node` gives each node a short unique name at once (the next ``nodes.new`` of its kind then finds its
default name free) and keeps its location until :func:`place` writes every kept location in one ``foreach_set``
(which does not update the tree). Builders call :func:`place` when a tree is complete; a node whose tree is never
placed only keeps its location at the origin.
"""

import itertools

import numpy as np

_serial = itertools.count(1)
_pending = {}                 # tree.as_pointer() -> [(node name, (x, y))] awaiting place()


def node(tree, idname, location=(0.0, 0.0), operation=None, parent=None, hide=True, name=None):
    """A new node of ``tree`` named ``name`` (or a short unique name), with its ``operation``, frame and hide flag;
    its ``location`` is set by :func:`place`."""
    n = tree.nodes.new(idname)
    n.name = name if name is not None else f"n{next(_serial)}"
    if operation is not None:
        n.operation = operation
    if parent is not None:
        n.parent = parent
    n.hide = hide
    _pending.setdefault(tree.as_pointer(), []).append((n.name, location))
    return n


def place(tree):
    """Set the locations of ``tree``'s nodes made by :func:`node` since the last call, in one ``foreach_set``."""
    pending = _pending.pop(tree.as_pointer(), None)
    if not pending:
        return
    index = {n.name: i for i, n in enumerate(tree.nodes)}
    loc = np.empty(2 * len(index), np.float32)
    tree.nodes.foreach_get("location", loc)
    for name, (x, y) in pending:
        i = index.get(name)
        if i is not None:
            loc[2 * i], loc[2 * i + 1] = x, y
    tree.nodes.foreach_set("location", loc)
