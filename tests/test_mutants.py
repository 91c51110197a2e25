"""The mutant list (tools/mutants.py, docs/testing.md) stays honest as the code moves: every mutant's original text
occurs exactly once in its file, changes it, and names test files that exist. Running the mutants is not part of the
suite (``python3.11 tools/dev.py mutants``); this only checks the list, in milliseconds."""

import importlib.util
import os
import unittest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_tool():
    spec = importlib.util.spec_from_file_location("prt_mutants_tool", os.path.join(ROOT, "tools", "mutants.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class MutantListTest(unittest.TestCase):

    def test_every_mutant_applies_once_and_names_its_tests(self):
        tool = load_tool()
        names = [m.name for m in tool.MUTANTS]
        self.assertEqual(len(names), len(set(names)))
        self.assertGreaterEqual(len(names), 25)
        for m in tool.MUTANTS:
            with self.subTest(m.name):
                self.assertTrue(m.file.startswith(("bake/", "sh/", "viewer/src/")), m.file)   # the shipped code
                self.assertNotEqual(m.original, m.replacement)
                tool.check(m)                         # raises SystemExit unless the text occurs exactly once
                self.assertTrue(m.tests)
                for t in m.tests:
                    self.assertTrue(os.path.isfile(os.path.join(ROOT, t)), t)


if __name__ == "__main__":
    unittest.main()
