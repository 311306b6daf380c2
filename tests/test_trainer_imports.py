"""The reference trainer (ovaug_train/) reads the shards like any trainer: no import of augment.

The one exception is ovaug_train/online.py, the on-the-fly path (``--on-the-fly PIPELINE``), which
renders samples with augment.online; it is imported only inside that branch of train(), so the
shard path never loads augment.
"""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_trainer_sources_never_import_augment():
    files = sorted(f for f in (REPO / "ovaug_train").rglob("*.py") if f.name != "online.py")
    assert files, "ovaug_train/ has no sources"
    bad = []
    for f in files:
        tree = ast.parse(f.read_text(), filename=str(f))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level > 1:  # from .. import x: outside the package
                    bad.append(f"{f.name}:{node.lineno}: relative import above ovaug_train/")
                names = [node.module or ""] if node.level == 0 else []
            elif isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", "")) in (
                    "import_module", "__import__"):
                names = [a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)]
            else:
                continue
            bad += [f"{f.name}:{node.lineno}: {n}" for n in names if n == "augment" or n.startswith("augment.")]
        # and no string that runs augment in a subprocess (python -m augment / the ovaug CLI)
        text = f.read_text()
        for needle in ("-m augment", "augment.cli", "\"ovaug\"", "'ovaug'"):
            if needle in text:
                bad.append(f"{f.name}: mentions {needle!r}")
    assert not bad, "ovaug_train/ must not use augment: " + "; ".join(bad)


def test_only_the_on_the_fly_branch_imports_the_online_module():
    """ovaug_train/online.py is imported by train.py only, inside a function (never at module level)."""
    users = []
    for f in sorted((REPO / "ovaug_train").rglob("*.py")):
        tree = ast.parse(f.read_text(), filename=str(f))
        top = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").endswith("online") and node.level == 1:
                users.append((f.name, id(node) in top))
    assert users == [("train.py", False)], users


def test_the_shard_path_loads_no_augment_module():
    """Importing the trainer and reading shards' index helpers loads no augment module."""
    import subprocess
    import sys
    code = ("import sys, ovaug_train.train, ovaug_train.data, ovaug_train.evaluate; "
            "bad = [m for m in sys.modules if m == 'augment' or m.startswith('augment.')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    if "No module named 'torch'" in r.stderr:
        import pytest
        pytest.skip("torch is not installed (optional: pip install -e '.[train]')")
    assert r.returncode == 0, r.stdout + r.stderr


def test_no_top_level_name_that_clashes_with_pypi_packages():
    """The wheel installs `augment` and `ovaug_train` only: `trainer` is Coqui TTS's trainer on PyPI."""
    import tomllib

    from setuptools import find_packages

    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    include = cfg["tool"]["setuptools"]["packages"]["find"]["include"]
    top = {p.split(".")[0] for p in find_packages(str(REPO), include=include)}
    assert top == {"augment", "ovaug_train"}, top
    assert cfg["project"]["scripts"]["ovaug-train"] == "ovaug_train.cli:main"
    assert not (REPO / "trainer").exists()
