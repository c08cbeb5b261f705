"""Files from others (weights, datasets, caches) are read without unpickling and without remote code."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGES = [Path(__file__).parents[1] / "genh2r_plugin", Path(__file__).parents[1] / "lerobot_policy_genh2r"]


def _calls():
    for package in PACKAGES:
        for path in package.rglob("*.py"):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, ast.Import | ast.ImportFrom):
                    names = [a.name for a in node.names] + [getattr(node, "module", "") or ""]
                    yield path, node, "import", names
                elif isinstance(node, ast.Call):
                    yield path, node, "call", ast.unparse(node.func)


def test_no_unpickling_and_no_remote_code():
    for path, node, kind, what in _calls():
        where = f"{path}:{node.lineno}"
        if kind == "import":
            assert not {"pickle", "dill", "joblib", "cloudpickle"} & set(what), where
            continue
        keywords = {k.arg: ast.unparse(k.value) for k in node.keywords}
        if what in ("torch.load",):
            assert keywords.get("weights_only") == "True", f"{where}: torch.load without weights_only=True"
        if what in ("np.load", "numpy.load"):
            assert keywords.get("allow_pickle", "False") == "False", f"{where}: np.load(allow_pickle=True)"
        assert keywords.get("trust_remote_code", "False") == "False", f"{where}: trust_remote_code"
