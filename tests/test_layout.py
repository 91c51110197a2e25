"""The import rules of the layout, checked on the source with ast (no Blender needed).

- ``sh/`` imports nothing outside ``sh/`` (the standard library, numpy and OpenEXR aside).
- ``bake/`` never imports ``ui/`` or ``operators/``.
- The imports between the modules of ``bake/`` form a DAG: no cycles, counting imports inside functions too.
- Inside ``bake/`` a function imports only Blender's own modules (bpy, mathutils: lazily); everything else is
  imported at the top of the module.
- ``bake/`` is the pipeline's stages, one subpackage each, plus two leaves (``bake/schema.py``, ``bake/errors.py``).
  :data:`STAGES` is the one table of the arrows allowed between the stages: each stage imports only the stages it
  names (and the leaves, ``sh``, the standard library, numpy and Blender); the table has no cycle, so every arrow points
  down; :data:`ONLY_THROUGH` narrows an arrow to the modules that may carry it.
"""

import ast
import os
import sys
import unittest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("sh", "bake", "operators", "ui")
LAZY_OK = {"bpy", "mathutils", "bpy_extras", "gpu", "addon_utils"}

# The stages of bake/ and the stages each may import (besides the leaves below and sh/). Written once; DEVELOPERS.md
# ("Code layout") describes it.
STAGES = {
    "scene": (),                                         # evaluated scene -> arrays: meshes, lamps, UV maps, texels
    "lighting": ("scene",),                              # the world, the lighting record and group, daytime, Auto Order
    "store": (),                                         # what a bake leaves behind: attributes, light-map images
    "transfer": ("scene", "lighting", "store"),          # the engine: plan, samples, rays, estimators, bounces
    "shading": ("scene", "lighting", "store"),           # the PRT materials, glossy, relighting, staleness
    "state": ("scene", "lighting", "store", "transfer", "shading"),   # scene.prt and the status the panels draw
    "export": ("scene", "lighting", "store", "shading"),  # the glTF format of a bake and what an export reads
}
LEAVES = ("schema", "errors")                            # bake/schema.py, bake/errors.py: import nothing of bake/
ONLY_THROUGH = {("transfer", "lighting"): {"bake.transfer.planning"}}   # the engine reads the lighting via its plan


def stage_of(module):
    """'bake.transfer.engine' -> 'transfer'; a leaf -> its name; 'bake' itself and modules outside bake/ -> None."""
    parts = module.split(".")
    return parts[1] if parts[0] == "bake" and len(parts) > 1 else None


def stage_arrows(graph):
    """{(stage, imported stage): [(module, line, imported module)]} of the imports between different stages (and
    leaves) of bake/, counting imports inside functions."""
    out = {}
    for name, edges in graph.items():
        a = stage_of(name)
        for target, line, _f in edges:
            b = stage_of(target)
            if a is not None and b is not None and a != b:
                out.setdefault((a, b), []).append((name, line, target))
    return out


def levels(table):
    """{stage: level}: 0 for a stage that imports no stage, else one above the highest it imports; raises ValueError
    on a cycle in the table."""
    out, busy = {}, set()

    def level(s):
        if s in out:
            return out[s]
        if s in busy:
            raise ValueError(f"cycle in the stage table through {s}")
        busy.add(s)
        out[s] = 1 + max((level(t) for t in table[s]), default=-1)
        busy.discard(s)
        return out[s]

    for s in table:
        level(s)
    return out


def disallowed(arrows, table=STAGES, leaves=LEAVES, only_through=ONLY_THROUGH):
    """[(module, line, imported module)] of the arrows the table does not allow: a stage importing a stage it does
    not name (or one of higher or equal level), a leaf importing anything of bake/, a narrowed arrow from another
    module, or a module outside any stage."""
    lv = levels(table)
    bad = []
    for (a, b), where in sorted(arrows.items()):
        for name, line, target in where:
            if a in leaves or a not in table:
                bad.append((name, line, target))
            elif b in leaves:
                continue
            elif b not in table or b not in table[a] or lv[b] >= lv[a]:
                bad.append((name, line, target))
            elif (a, b) in only_through and name not in only_through[(a, b)]:
                bad.append((name, line, target))
    return bad


def module_name(path, root=ROOT):
    """'bake/lighting/world.py' -> 'bake.lighting.world'; 'bake/__init__.py' -> 'bake'."""
    rel = os.path.relpath(path, root)[:-3].split(os.sep)
    if rel[-1] == "__init__":
        rel = rel[:-1]
    return ".".join(rel)


def imports_of(name, source, modules):
    """[(imported module, line, inside a function)] of a module's source; relative imports are resolved against
    ``name`` and, for ``from . import x``, to the submodule x when ``modules`` has it."""
    tree = ast.parse(source)
    package = name if name in modules and any(m.startswith(name + ".") for m in modules) else name.rpartition(".")[0]
    out = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".") if package else []
                    base = base[:len(base) - (child.level - 1)] if child.level > 1 else base
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                names = [f"{target}.{a.name}" if target else a.name for a in child.names]
                subs = [n for n in names if n in modules]
                out.extend((t, child.lineno, in_function) for t in (subs or [target]))
            visit(child, nested)

    visit(tree, False)
    return out


def source_modules(root=ROOT, packages=PACKAGES):
    """{module name: source} of every .py file in the add-on's packages."""
    found = {}
    for package in packages:
        for dirpath, _dirs, files in os.walk(os.path.join(root, package)):
            for f in sorted(files):
                if f.endswith(".py"):
                    path = os.path.join(dirpath, f)
                    with open(path, encoding="utf-8") as fh:
                        found[module_name(path, root)] = fh.read()
    return found


def import_graph(sources):
    """{module: [(imported module, line, in function)]} for the given {module: source}."""
    modules = set(sources)
    return {name: imports_of(name, src, modules) for name, src in sources.items()}


def find_cycle(graph, within):
    """A list of modules forming an import cycle among the modules starting with ``within``, or None."""
    inside = {m for m in graph if m == within or m.startswith(within + ".")}
    edges = {m: sorted({t for t, _l, _f in graph[m] if t in inside and t != m and t != within}) for m in inside}
    state, stack = {}, []

    def dfs(m):
        state[m] = 1
        stack.append(m)
        for t in edges[m]:
            if state.get(t) == 1:
                return stack[stack.index(t):] + [t]
            if t not in state:
                cycle = dfs(t)
                if cycle:
                    return cycle
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(inside):
        if m not in state:
            cycle = dfs(m)
            if cycle:
                return cycle
    return None


class TestChecker(unittest.TestCase):
    """The checker itself finds what it is meant to find (on made-up sources)."""

    def test_relative_imports_resolve(self):
        sources = {"bake": "", "bake.a": "from . import b\nfrom .c import X\nfrom .. import sh\nfrom ..ui import p\n",
                   "bake.b": "", "bake.c": "", "sh": "", "ui": "", "ui.p": ""}
        got = [t for t, _l, _f in import_graph(sources)["bake.a"]]
        self.assertEqual(got, ["bake.b", "bake.c", "sh", "ui.p"])

    def test_cycle_through_a_function_import_is_found(self):
        sources = {"bake": "", "bake.a": "from . import b\n", "bake.b": "def f():\n    from . import c\n",
                   "bake.c": "import numpy\nfrom .a import thing\n"}
        graph = import_graph(sources)
        self.assertEqual(find_cycle(graph, "bake"), ["bake.a", "bake.b", "bake.c", "bake.a"])
        self.assertEqual([f for _t, _l, f in graph["bake.b"]], [True])
        sources["bake.c"] = "import numpy\n"
        self.assertIsNone(find_cycle(import_graph(sources), "bake"))


    def test_an_arrow_the_table_lacks_is_found(self):
        table = {"low": (), "high": ("low",)}
        sources = {"bake": "", "bake.low": "", "bake.low.a": "from ..high import b\n", "bake.high": "",
                   "bake.high.b": "from ..low import a\nfrom .. import schema\n", "bake.schema": ""}
        arrows = stage_arrows(import_graph(sources))
        self.assertEqual(disallowed(arrows, table, ("schema",), {}), [("bake.low.a", 1, "bake.high.b")])
        self.assertEqual(disallowed(arrows, table, ("schema",), {("high", "low"): {"bake.high.c"}}),
                         [("bake.high.b", 1, "bake.low.a"), ("bake.low.a", 1, "bake.high.b")])

    def test_a_cycle_in_the_table_is_found(self):
        self.assertEqual(levels({"a": (), "b": ("a",), "c": ("a", "b")}), {"a": 0, "b": 1, "c": 2})
        with self.assertRaises(ValueError):
            levels({"a": ("b",), "b": ("a",)})


class TestLayout(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.graph = import_graph(source_modules())

    def test_sees_the_tree(self):
        self.assertIn("bake.lighting.world", self.graph)
        self.assertIn("bake.lighting.lighting", [t for t, _l, _f in self.graph["bake.lighting.world"]])
        self.assertIn(("transfer", "store"), stage_arrows(self.graph))

    def test_every_module_of_bake_is_in_a_stage_or_a_leaf(self):
        for name in self.graph:
            if name.startswith("bake."):
                with self.subTest(module=name):
                    self.assertIn(stage_of(name), set(STAGES) | set(LEAVES))
                    if stage_of(name) in LEAVES:
                        self.assertEqual(name, f"bake.{stage_of(name)}")     # a leaf is a module, not a package

    def test_the_stage_table_has_no_cycle(self):
        lv = levels(STAGES)
        for stage, below in STAGES.items():
            for b in below:
                self.assertLess(lv[b], lv[stage], f"{stage} -> {b}")

    def test_each_stage_imports_only_what_the_table_allows(self):
        for name, line, target in disallowed(stage_arrows(self.graph)):
            with self.subTest(module=name, line=line):
                self.fail(f"{name}:{line} imports {target}: not an arrow of STAGES (tests/test_layout.py)")

    def test_every_arrow_of_the_table_is_used(self):
        """The table says what the code does, not more: an arrow nothing uses is dropped from it."""
        arrows = stage_arrows(self.graph)
        for stage, below in STAGES.items():
            for b in below:
                with self.subTest(arrow=(stage, b)):
                    self.assertIn((stage, b), arrows)

    def test_sh_imports_nothing_outside_sh(self):
        allowed = set(sys.stdlib_module_names) | {"numpy", "OpenEXR", "Imath"}
        for name, edges in self.graph.items():
            if not (name == "sh" or name.startswith("sh.")):
                continue
            for target, line, _f in edges:
                with self.subTest(module=name, line=line, imports=target):
                    top = target.split(".")[0]
                    self.assertTrue(top == "sh" or (top not in PACKAGES and top in allowed), target)

    def test_bake_never_imports_ui_or_operators(self):
        for name, edges in self.graph.items():
            if name.startswith("bake"):
                for target, line, _f in edges:
                    with self.subTest(module=name, line=line):
                        self.assertNotIn(target.split(".")[0], {"ui", "operators"}, f"{name} imports {target}")

    def test_no_cycles_in_bake(self):
        self.assertIsNone(find_cycle(self.graph, "bake"))

    def test_no_cycles_at_all(self):
        for package in PACKAGES:
            with self.subTest(package=package):
                self.assertIsNone(find_cycle(self.graph, package))

    def test_function_level_imports_in_bake_are_blenders_only(self):
        for name, edges in self.graph.items():
            if name.startswith("bake"):
                for target, line, in_function in edges:
                    if in_function:
                        with self.subTest(module=name, line=line):
                            self.assertIn(target.split(".")[0], LAZY_OK, f"{name}:{line} imports {target} in a "
                                          "function: import it at the top of the module")


if __name__ == "__main__":
    unittest.main()
