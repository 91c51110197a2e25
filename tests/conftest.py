# Puts the repository root and tests/ on sys.path (pytest runs with --import-mode=importlib because the repository
# root is itself a package: the add-on's __init__.py).
import os
import sys

_here = os.path.dirname(os.path.abspath(__file__))
for _p in (os.path.dirname(_here), _here):
    if _p not in sys.path:
        sys.path.insert(0, _p)
