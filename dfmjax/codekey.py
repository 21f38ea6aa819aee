"""A digest of the library's source code, to key result caches by the code that made them.

:func:`code_key` hashes every source file of the package, or only the files of some
modules and of every library module they import (transitively), so that an edit elsewhere
does not throw away an expensive result it cannot have changed.
"""

from __future__ import annotations

import hashlib
import os
from typing import Optional, Sequence

__all__ = ["code_key"]


def code_key(package_dir: Optional[str] = None, modules: Optional[Sequence[str]] = None) -> str:
    """A digest of the library's source files (names and bytes).

    Result caches of the benchmark scripts are keyed by it, so that a change in the code
    that produced a result invalidates it. ``modules=None``: every file (``dfmjax/**/*.py``);
    else only the files of these modules (``"evaluation"``, ``"inference"``, ...) and of every
    library module they import, transitively (top-level and function-level imports), so that
    an edit elsewhere in the library does not throw away an expensive, unaffected result.
    """
    if package_dir is None:
        package_dir = os.path.dirname(os.path.abspath(__file__))
    paths = []
    for root, dirs, files in os.walk(package_dir):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        paths += [os.path.join(root, n) for n in sorted(files) if n.endswith(".py")]
    if modules is not None:
        paths = sorted(_import_closure(package_dir, paths, modules))
    h = hashlib.sha256()
    for path in paths:
        h.update(os.path.relpath(path, package_dir).replace(os.sep, "/").encode() + b"\0")
        with open(path, "rb") as f:
            h.update(f.read())
        h.update(b"\0")
    return h.hexdigest()[:16]


def _import_closure(package_dir: str, paths: Sequence[str], modules: Sequence[str]) -> set:
    """The files of ``modules`` and of the library modules they import, transitively."""
    import ast

    pkg = os.path.basename(package_dir)

    def mod_of(path):
        rel = os.path.relpath(path, package_dir)[:-3].replace(os.sep, ".")
        return rel[: -len(".__init__")] if rel.endswith("__init__") else rel

    by_mod = {mod_of(p): p for p in paths}

    def files_of(m):  # a package stands for all of its files
        return [p for k, p in by_mod.items() if k == m or k.startswith(m + ".")]

    seen, todo = set(), [f for m in modules for f in files_of(m)]
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        with open(path) as f:
            tree = ast.parse(f.read())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for n in names:
                if n.startswith(pkg + "."):
                    n = n[len(pkg) + 1:]
                    while n and n not in by_mod:
                        n = n.rpartition(".")[0]
                    if n:
                        todo.extend(files_of(n) if n not in by_mod or by_mod[n].endswith("__init__.py") else [by_mod[n]])
    return seen
