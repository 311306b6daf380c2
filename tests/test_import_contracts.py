"""The layers of the package and who may import whom (docs/code-layout.md, issue #12).

    cli ─► stages ─► { dsp, align, io, recipes }      io ─► dsp (data types only)
                only stages/pipeline chains stages     dsp ─► nothing of ours but constants and errors

Every import statement counts, also those inside functions (a lazy import is still a dependency).
"""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "augment"
LEAVES = {"augment.constants", "augment.errors"}
# stage helpers: shared by stages, chain nothing (the dataset card is written by the shards stage)
STAGE_HELPERS = {"common", "progress", "plots", "shard_plan", "card", "long_inputs"}  # long_inputs: how records load
CHAINS = {"pipeline"}  # the one stage module that runs other stages


def _module_name(path: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    is_pkg = parts[-1] == "__init__"
    return ".".join(parts[:-1] if is_pkg else parts), is_pkg


def imports_of(path: Path) -> set[str]:
    """Absolute names of the ``augment`` modules (or module.name) ``path`` imports anywhere."""
    me, is_pkg = _module_name(path)
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "augment"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = me.split(".")
                if not is_pkg:
                    base = base[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] == "augment":
                out |= {f"{mod}.{a.name}" for a in node.names} if mod == "augment" else {mod}
    return out


def modules():
    return sorted((_module_name(p)[0], p) for p in PKG.rglob("*.py"))


def layer(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 2 else mod


def violations(rule) -> list[str]:
    bad = []
    for mod, path in modules():
        for imp in sorted(imports_of(path)):
            why = rule(mod, imp)
            if why:
                bad.append(f"{mod} imports {imp}: {why}")
    return bad


def test_dsp_imports_only_dsp_constants_and_errors():
    def rule(mod, imp):
        if layer(mod) == "dsp" and not (imp.startswith("augment.dsp") or imp in LEAVES):
            return "the DSP core takes arrays in and gives arrays out"
    assert violations(rule) == []


def test_io_imports_no_stages_recipes_or_cli():
    def rule(mod, imp):
        if layer(mod) == "io" and layer(imp) in ("stages", "recipes", "augment.cli"):
            return "io is below the stages"
    assert violations(rule) == []


def test_align_and_recipes_import_no_stages_or_cli():
    def rule(mod, imp):
        if layer(mod) in ("align", "recipes") and layer(imp) in ("stages", "augment.cli"):
            return "a library layer below the stages"
    assert violations(rule) == []


def test_only_the_pipeline_chains_stages():
    def rule(mod, imp):
        if layer(mod) != "stages" or layer(imp) != "stages" or imp.startswith(mod):
            return None
        own, other = mod.split(".")[2], imp.split(".")[2]
        if own in CHAINS or other in STAGE_HELPERS:
            return None
        return "a stage may use the stage helpers, but only stages/pipeline runs other stages"
    assert violations(rule) == []


def test_nothing_imports_the_cli():
    def rule(mod, imp):
        if imp.startswith("augment.cli") and not mod.startswith("augment.cli"):
            return "the CLI is the top of the house"
    assert violations(rule) == []


@pytest.mark.parametrize("rule_name", ["dsp", "stages"])
def test_contract_checker_catches_a_violation(tmp_path, monkeypatch, rule_name):
    """The checker itself: a planted bad import is reported (so an empty list means something)."""
    fake = tmp_path / "augment"
    (fake / "dsp").mkdir(parents=True)
    (fake / "stages").mkdir()
    (fake / "dsp" / "bad.py").write_text("def f():\n    from augment.io.sofa import read_sofa\n")
    (fake / "stages" / "estimate.py").write_text("from .shards import build_shards\n")
    monkeypatch.setattr(__import__(__name__), "PKG", fake)
    got = violations(lambda mod, imp: "x" if (
        (rule_name == "dsp" and layer(mod) == "dsp" and not imp.startswith("augment.dsp"))
        or (rule_name == "stages" and mod == "augment.stages.estimate" and imp == "augment.stages.shards")) else None)
    assert got == (["augment.dsp.bad imports augment.io.sofa: x"] if rule_name == "dsp"
                   else ["augment.stages.estimate imports augment.stages.shards: x"])
