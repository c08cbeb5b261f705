"""The package's layers import one way: geometry -> scenes -> sim -> demos -> policies -> the commands.

Every ``genh2r_plugin`` import in every module (top level or inside a function) is read with ``ast`` and
checked against the layer order; an import that goes up a layer fails here, naming the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).parents[1] / "genh2r_plugin"

# The first path component under genh2r_plugin/ -> its layer. Lower layers never import higher ones.
LAYERS = {
    "constants": 0,
    "geometry": 0,
    "observation": 0,
    "post_grasp": 0,
    "motion": 0,
    "scenes": 1,
    "sim": 2,
    "demos": 3,
    "lerobot_compat": 0,  # every patch to LeRobot internals (it imports no other module of ours)
    "policies": 4,
    "lerobot_env": 5,
    "dagger": 5,
    "reproduce": 5,
    "viz": 5,
    "diagnostics": 5,
    "__init__": 5,  # the package's __init__ registers the task
}


def _layer_of(parts: tuple[str, ...]) -> int:
    name = parts[0].removesuffix(".py")
    if name not in LAYERS:
        raise AssertionError(f"genh2r_plugin/{'/'.join(parts)}: no layer for {name!r}; add it to LAYERS")
    return LAYERS[name]


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module under genh2r_plugin) of every import of the package in ``path``."""
    rel = path.relative_to(PACKAGE).parts
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the module's package
                base = list(rel[:-1])[: len(rel) - node.level]
                target = [*base, *(node.module.split(".") if node.module else [])]
                names = [target] if node.module else [[*target, a.name] for a in node.names]
            elif node.module and node.module.startswith("genh2r_plugin"):
                names = [node.module.split(".")[1:]]
            else:
                continue
            out += [(node.lineno, ".".join(n)) for n in names if n]
        elif isinstance(node, ast.Import):
            out += [
                (node.lineno, a.name.split(".", 1)[1])
                for a in node.names
                if a.name.startswith("genh2r_plugin.")
            ]
    return out


def test_no_module_imports_a_higher_layer():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        own = _layer_of(rel.parts)
        for line, module in _imports(path):
            if _layer_of(tuple(module.split("."))) > own:
                upward.append(f"genh2r_plugin/{rel.as_posix()}:{line} imports {module} (a higher layer)")
    assert not upward, "\n".join(upward)
