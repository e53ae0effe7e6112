"""The package's layers: every import of the project's own modules runs downward.

``recon_env`` is five folders on five floors (README.md, "Layout"): ``envs`` (the entry points)
over ``eval`` (episodes, metrics, the benchmark) over ``policies`` (the policy format, the
shield) over ``task`` (the batched team, hooks, observations) over ``sim`` (the model and its
kernels). A module may import its own folder and the floors below; the package's top
(``recon_env/__init__.py``, ``cli``) may import anything, and nothing below imports it
(``_version`` is the one leaf every floor may read). Every import counts: at module level,
inside functions, under ``TYPE_CHECKING``, and the dotted names given to
``importlib.import_module`` / ``sys.modules.get``.
"""

from __future__ import annotations

import ast
import re
import sys
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "recon_env"
FLOORS = ("sim", "task", "policies", "eval", "envs")  # bottom to top
DOTTED = re.compile(r"^recon_env(\.[A-Za-z_][A-Za-z0-9_]*)*$")


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every ``recon_env`` module ``path`` names in an import, resolved to dotted names."""
    tree = ast.parse(path.read_text(), str(path))
    here = _module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # `from pkg import module` names the module; `from mod import name`, the module
            out.update(f"{mod}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Call) and node.args:
            arg = node.args[0]
            func = ast.unparse(node.func)
            if (
                func.endswith(("import_module", "modules.get"))
                and isinstance(arg, ast.Constant)
                and isinstance(arg.value, str)
            ):
                out.add(arg.value)
    return {m for m in out if DOTTED.match(m)}


def _graph() -> dict[str, set[str]]:
    files = sorted(PKG.rglob("*.py"))
    modules = {_module_name(p) for p in files}
    graph: dict[str, set[str]] = {}
    for path in files:
        name = _module_name(path)
        targets = set()
        for imp in _imports(path):
            while imp and imp not in modules:  # `from recon_env.sim import kernels`: a module
                imp = imp.rpartition(".")[0]  # ... or a name inside one
            if imp and imp != name:
                targets.add(imp)
        graph[name] = targets
    return graph


def _floor(module: str) -> int | None:
    """The floor of ``module``: 0-4 for the five folders, None for the package's top."""
    parts = module.split(".")
    if len(parts) >= 2 and parts[1] in FLOORS:
        return FLOORS.index(parts[1])
    return None


def test_the_five_floors_exist_and_nothing_else_sits_at_the_top():
    top = {p.stem for p in PKG.glob("*.py")} | {
        p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()
    }
    assert top == {"__init__", "__main__", "cli", "_version", *FLOORS}


def test_imports_run_downward_only():
    back = []
    for module, targets in _graph().items():
        here = _floor(module)
        for target in targets:
            there = _floor(target)
            if target == "recon_env._version":
                continue
            if there is None and here is not None:
                back.append(f"{module} -> {target} (the package's top)")
            elif here is not None and there is not None and there > here:
                back.append(f"{module} ({FLOORS[here]}) -> {target} ({FLOORS[there]})")
    assert not back, "imports running back up:\n" + "\n".join(sorted(back))


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _folders(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    def room(m: str) -> str:
        parts = m.split(".")
        return ".".join(parts[:2]) if _floor(m) is not None else m

    rooms: dict[str, set[str]] = defaultdict(set)
    for m, ts in graph.items():
        rooms[room(m)].update(room(t) for t in ts if room(t) != room(m))
    return rooms


@pytest.mark.parametrize("grain", ["files", "folders"])
@pytest.mark.slow
def test_no_import_cycles(grain):
    graph = _graph()
    if grain == "folders":
        graph = _folders(graph)
    assert _cycles(graph) == []


def test_the_checks_see_what_they_claim(tmp_path, monkeypatch):
    """The scan finds imports inside functions, under TYPE_CHECKING, relative ones and the
    dotted names given to import_module; the cycle finder finds a two-module cycle."""
    pkg = tmp_path / "recon_env" / "sim"
    pkg.mkdir(parents=True)
    (tmp_path / "recon_env" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    src = pkg / "a.py"
    src.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from recon_env.envs.x import Y\n"
        "def f():\n    from recon_env.task import team\n"
        "    import importlib\n    importlib.import_module('recon_env.eval.rollout')\n"
        "from . import b\nfrom ..policies import shield\n"
    )
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    got = _imports(src)
    assert {
        "recon_env.envs.x.Y",
        "recon_env.task.team",
        "recon_env.eval.rollout",
        "recon_env.sim.b",
        "recon_env.policies.shield",
    } <= got
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    assert _floor("recon_env.envs.x") == 4 and _floor("recon_env.cli") is None


def test_no_module_basename_names_two_things():
    seen: dict[str, list[str]] = defaultdict(list)
    for path in PKG.rglob("*.py"):
        if path.name not in ("__init__.py", "__main__.py"):
            seen[path.stem].append(str(path.relative_to(ROOT)))
    for path in PKG.rglob("__init__.py"):
        if path.parent != PKG:
            seen[path.parent.name].append(str(path.parent.relative_to(ROOT)) + "/")
    twice = {k: v for k, v in seen.items() if len(v) > 1}
    assert not twice, twice


def test_the_readme_layout_lists_each_folder_with_its_modules():
    readme = (ROOT / "README.md").read_text()
    layout = readme[readme.index("## Layout") :].split("```")[1]
    blocks: dict[str, str] = {}
    current = None
    for line in layout.splitlines():
        m = re.match(r"^  (\w+)/\s+(.*)$", line)
        if m:
            current = m.group(1)
            blocks[current] = m.group(2)
        elif current and line.startswith("    "):
            blocks[current] += " " + line.strip()
        else:
            current = None
    assert list(blocks) == list(reversed(FLOORS)), "the floors, top first"
    for floor, text in blocks.items():
        for path in sorted((PKG / floor).iterdir()):
            name = path.stem
            if name.startswith("_") or name == "__pycache__":
                continue
            if path.suffix == ".py" or (path / "__init__.py").exists():
                assert re.search(rf"\b{name}\b", text), f"{floor}/{path.name} is not in the layout"
        for sub in (PKG / floor).iterdir():
            if (sub / "__init__.py").exists():
                for path in sub.glob("*.py"):
                    if not path.stem.startswith("_"):
                        assert re.search(rf"\b{path.stem}\b", text), f"{sub.name}/{path.name}"


def test_the_contributor_page_names_files_that_exist_and_counts_them():
    """CONTRIBUTING.md, "Where a change goes": each recipe's count is its number of steps, and
    every file it names (other than the NAME placeholders) exists, with the functions named
    beside them."""
    page = (ROOT / "CONTRIBUTING.md").read_text()
    part = page[page.index("## Where a change goes") : page.index("## The standards")]
    recipes = re.findall(r"\*\*A new ([a-z ]+): (\d+) files\*\*(.*?)(?=\*\*A new |\Z)", part, re.S)
    assert [r[0] for r in recipes] == ["observation hook", "fault model", "entry point"]
    for what, count, body in recipes:
        steps = re.findall(r"^(\d+)\. ", body, re.M)
        assert len(steps) == int(count), what
        for path in re.findall(r"`((?:recon_env|tests|docs)/[\w/.]+)`", body):
            if "NAME" not in path:
                assert (ROOT / path).is_file(), f"{what}: {path}"
    for name, module in (
        ("register_observation", "recon_env/task/hooks.py"),
        ("observation_names", "recon_env/task/hooks.py"),
        ("compiled_form", "recon_env/task/hooks.py"),
        ("checked_fields", "recon_env/sim/validate.py"),
        ("_fault_state", "recon_env/sim/core.py"),
        ("jammed1", "recon_env/sim/kernels/equations.py"),
        ("class Episodes", "recon_env/task/episode.py"),
        ("def policy_fit", "recon_env/envs/environment.py"),
    ):
        assert name in (ROOT / module).read_text(), (name, module)
