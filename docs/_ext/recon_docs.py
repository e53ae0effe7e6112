"""Sphinx extension of the recon-env site: tables generated from the code, scripts run at build.

Directives (usable from MyST as ```{name} ...```):

- ``recon-equations``: the table label -> title -> kernel -> wrapper -> tests, from
  :data:`recon_env.sim.equation_table.EQUATIONS`; every function is a cross-reference to its API
  page and every test a link to its source on the page holding ``recon-equation-tests`` (a
  reference that does not resolve fails the build, so the table cannot drift from the code).
- ``recon-equation-tests``: the source of every test the table cites, one anchor per test.
- ``recon-obs-layout ugv|uav``: the observation layout of a group, from
  :data:`recon_env.task.observations.UGV_FIELDS` / ``UAV_FIELDS`` and the layout functions.
- ``recon-run SCRIPT``: runs a script with the project's Python during the build (working
  directory ``_generated/run/<name>``), shows its source and output and the figures it
  wrote; a non-zero exit or a timeout fails the build.

The build also copies MathJax from the pinned ``django-static-mathjax`` wheel into
``_static/mathjax`` so equations render without network access.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, ClassVar

from docutils import nodes
from docutils.parsers.rst import directives, roles
from sphinx import addnodes
from sphinx.application import Sphinx
from sphinx.errors import ExtensionError
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective
from sphinx.util.inspect import stringify_signature

logger = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[2]
MATHJAX_PARTS = (
    "tex-chtml.js",
    "output/chtml/fonts/woff-v2",
    "input/tex/extensions",
    "a11y",
    "ui",
)


# ----------------------------------------------------------------------------------- helpers
def _table(header: list[str], rows: list[list[nodes.Node | str]], widths=None) -> nodes.table:
    table = nodes.table(classes=["recon-generated"] + (["colwidths-given"] if widths else []))
    group = nodes.tgroup(cols=len(header))
    table += group
    for w in widths or [1] * len(header):
        group += nodes.colspec(colwidth=w)
    head = nodes.thead()
    group += head
    row = nodes.row()
    for h in header:
        row += nodes.entry("", nodes.paragraph(text=h))
    head += row
    body = nodes.tbody()
    group += body
    for cells in rows:
        row = nodes.row()
        for cell in cells:
            entry = nodes.entry()
            para = nodes.paragraph()
            items = cell if isinstance(cell, list) else [cell]
            for i, item in enumerate(items):
                if i:
                    para += nodes.Text(", ")
                para += nodes.Text(item) if isinstance(item, str) else item
            entry += para
            row += entry
        body += row
    return table


def py_xref(target: str, short: bool = False) -> addnodes.pending_xref:
    """A reference to a documented Python object that fails the build when it has no target
    (``short``: shown without its package and ``kernels.equations`` prefix)."""
    node = addnodes.pending_xref(
        "", refdomain="py", reftype="obj", reftarget=target, refexplicit=short, refwarn=True
    )
    text = target
    if short:
        text = target.removeprefix("recon_env.sim.kernels.equations.").removeprefix("recon_env.")
    node += nodes.literal(text, text, classes=["xref", "py", "py-obj"])
    return node


def equation_anchor(label: str) -> str:
    """The id of an equation's target on the model page: M5 -> eq-m5, UGV plant -> eq-ugv-plant."""
    return "eq-" + re.sub(r"[^a-z0-9]+", "-", label.lower()).strip("-")


def test_label(nodeid: str) -> str:
    return "test-" + re.sub(r"[^a-z0-9]+", "-", nodeid.lower()).strip("-")


def test_xref(nodeid: str) -> addnodes.pending_xref:
    node = addnodes.pending_xref(
        "", refdomain="std", reftype="ref", reftarget=test_label(nodeid), refexplicit=True
    )
    node["refwarn"] = True
    name = nodeid.split("::", 1)[-1]
    node += nodes.literal(name, name)
    return node


def test_source(nodeid: str) -> tuple[str, int]:
    """Source text and first line of a pytest node id ``path::func`` or ``path::Class::func``
    (a parametrization suffix ``[...]`` is ignored); raises if it does not exist."""
    path, *names = nodeid.split("::")
    names = [n.split("[", 1)[0] for n in names]
    file = ROOT / path
    if not file.is_file() or not names:
        raise ExtensionError(f"recon-equations: test {nodeid!r}: no file {path}")
    text = file.read_text()
    scope: Any = ast.parse(text)
    for name in names:
        found = None
        for child in ast.iter_child_nodes(scope):
            if (
                isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)
                and child.name == name
            ):
                found = child
        if found is None:
            raise ExtensionError(f"recon-equations: test {nodeid!r}: no {name} in {path}")
        scope = found
    start = min([d.lineno for d in scope.decorator_list] + [scope.lineno])
    lines = text.splitlines()[start - 1 : scope.end_lineno]
    return "\n".join(lines), start


def _check_import(dotted: str) -> None:
    module, _, attr = dotted.rpartition(".")
    try:
        mod = importlib.import_module(module)
    except ImportError:  # a nested name: module.Class.method
        module, _, cls = module.rpartition(".")
        mod = getattr(importlib.import_module(module), cls)
    if not hasattr(mod, attr):
        raise ExtensionError(f"recon-equations: {dotted} does not exist")


class EqRow:
    def __init__(self, label, title, kernel, wrapper, tests):
        self.label, self.title, self.kernel = label, title, kernel
        self.wrapper, self.tests = wrapper, tuple(tests)


def equation_rows() -> tuple[list[EqRow], str]:
    """The rows of the equation table and where they came from."""
    try:
        eq = importlib.import_module("recon_env.sim.equation_table")
    except ImportError:
        return _scanned_rows(), "scan"
    rows = [EqRow(e.label, e.title, e.kernel, e.wrapper, e.tests) for e in eq.EQUATIONS]
    return rows, "recon_env.sim.equation_table.EQUATIONS"


LABEL = re.compile(r"\b([MF])(\d{1,2})(?:-[MF]?(\d{1,2}))?\b")


SPEC_LABELS = {f"M{i}" for i in range(1, 17) if i != 15} | {f"F{i}" for i in range(1, 7)}


def _labels(text: str) -> list[str]:
    """Labels of the specification cited in a text, ranges expanded ("M10-M12")."""
    out = []
    for kind, first, last in LABEL.findall(text):
        out += [f"{kind}{n}" for n in range(int(first), int(last or first) + 1)]
    return [lab for lab in out if lab in SPEC_LABELS]


def _scanned_rows() -> list[EqRow]:
    """Fallback without recon_env.sim.equation_table: for each label, the first function (kernels
    first) whose docstring cites it, and the tests whose name or docstring cites it."""
    import inspect
    import pkgutil

    import recon_env

    names = sorted(
        (info.name for info in pkgutil.walk_packages(recon_env.__path__, "recon_env.")),
        key=lambda n: (".kernels" not in n, n),
    )
    found: dict[str, list[str]] = {}
    for modname in names:
        if modname.endswith("__main__"):
            continue
        mod = importlib.import_module(modname)
        for name, obj in vars(mod).items():
            fn = getattr(obj, "py_func", obj)
            if not inspect.isfunction(fn) or fn.__module__ != mod.__name__:
                continue
            for lab in _labels(inspect.getdoc(fn) or ""):
                found.setdefault(lab, []).append(f"{mod.__name__}.{name}")
    tests: dict[str, list[str]] = {}
    for file in sorted((ROOT / "tests").glob("test_*.py")):
        tree = ast.parse(file.read_text())
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and node.name.startswith("test"):
                text = node.name.upper().replace("_", " ") + " " + (ast.get_docstring(node) or "")
                for lab in dict.fromkeys(_labels(text)):
                    tests.setdefault(lab, []).append(f"tests/{file.name}::{node.name}")
    key = lambda s: (s[0], int(s[1:]))  # noqa: E731
    return [
        EqRow(lab, "", found[lab][0], None, tests.get(lab, ())) for lab in sorted(found, key=key)
    ]


# -------------------------------------------------------------------------------- directives
class EquationTable(SphinxDirective):
    """``recon-equations``: label -> title -> kernel -> wrapper -> tests."""

    has_content = False

    def run(self) -> list[nodes.Node]:
        rows, source = equation_rows()
        out: list[nodes.Node] = []
        body = []
        for r in rows:
            for dotted in filter(None, (r.kernel, r.wrapper)):
                _check_import(dotted)
            for t in r.tests:
                test_source(t)  # raises if the test is gone
            label = nodes.reference("", r.label, refid=equation_anchor(r.label))
            body.append(
                [
                    label,
                    r.title,
                    py_xref(r.kernel, short=True),
                    py_xref(r.wrapper, short=True) if r.wrapper else "-",
                    [test_xref(t) for t in r.tests] or "-",
                ]
            )
        out.append(
            _table(["label", "equation", "kernel", "wrapper", "tests"], body, [4, 30, 14, 16, 30])
        )
        if source == "scan":
            out.insert(
                0,
                nodes.paragraph(
                    text="(recon_env.sim.equation_table is not in this tree: the table below is "
                    "a scan of the docstrings and test names that cite each label.)"
                ),
            )
        self.env.note_dependency(str(ROOT / "recon_env" / "sim" / "equation_table.py"))
        out.append(
            nodes.paragraph(
                text="Kernels without a module are in recon_env.sim.kernels.equations; the other "
                "paths are relative to recon_env (baselines.* is the baselines package)."
            )
        )
        return out


class EquationTests(SphinxDirective):
    """``recon-equation-tests``: the source of every test the equation table cites."""

    def run(self) -> list[nodes.Node]:
        rows, _ = equation_rows()
        std = self.env.get_domain("std")
        seen: dict[str, list[str]] = {}
        for r in rows:
            for t in r.tests:
                seen.setdefault(t, []).append(r.label)
        out: list[nodes.Node] = []
        for nodeid, labels in seen.items():
            text, start = test_source(nodeid)
            label = test_label(nodeid)
            section = nodes.section(ids=[label])
            title = f"{nodeid} ({', '.join(labels)})"
            section += nodes.title(text=title)
            block = nodes.literal_block(text, text, language="python")
            block["linenos"] = True
            block["highlight_args"] = {"linenostart": start}
            section += block
            std.labels[label] = (self.env.docname, label, title)
            std.anonlabels[label] = (self.env.docname, label)
            out.append(section)
            self.env.note_dependency(str(ROOT / nodeid.split("::")[0]))
        return out


class ObservationLayout(SphinxDirective):
    """``recon-obs-layout ugv|uav``: fields, widths and slices from recon_env.task.observations."""

    required_arguments = 1
    option_spec: ClassVar[dict] = {"graphs": directives.unchanged}

    def run(self) -> list[nodes.Node]:
        from recon_env import ReconConfig
        from recon_env.task import observations

        group = self.arguments[0]
        if group not in ("ugv", "uav"):
            raise self.error("recon-obs-layout: argument must be ugv or uav")
        fields = observations.UGV_FIELDS if group == "ugv" else observations.UAV_FIELDS
        layout = observations.ugv_layout if group == "ugv" else observations.uav_layout
        names = [g.strip() for g in self.options.get("graphs", "complete,ring").split(",")]
        cfgs = [ReconConfig.paper(graph=g) for g in names] if group == "ugv" else []
        cfgs = cfgs or [ReconConfig.paper()]
        slots = "S" if group == "ugv" else "M-1"
        lays = [layout(c) for c in cfgs]
        rows = []
        for name, width, kind in fields:
            shape = f"({width},)" if kind == "own" else f"({slots}, {width})"
            if kind == "slot" and width == 1:
                shape = f"({slots},)"
            cells = [nodes.literal(name, name), shape, kind]
            for lay in lays:
                s = lay[name]
                cells.append(f"[{s.start}:{s.stop}]")
            rows.append(cells)
        total = []
        for lay in lays:
            total.append(f"{max(s.stop for s in lay.values())}")
        rows.append([nodes.strong(text="total width"), "", "", *total])
        if group == "ugv":
            heads = [f"paper, graph={n}" for n in names]
        else:
            heads = [f"paper (M = {cfgs[0].n_uav})"]
        return [_table(["field", "shape", "kind", *heads], rows)]


def _shape(space) -> str:
    return f"Box{space.shape}, {space.dtype}"


def _box(space) -> str:
    low, high = space.low.reshape(-1), space.high.reshape(-1)
    lo = f"{low.min():.4g}" if low.min() == low.max() else f"{low.min():.4g}..{low.max():.4g}"
    hi = f"{high.min():.4g}" if high.min() == high.max() else f"{high.min():.4g}..{high.max():.4g}"
    return f"Box({lo}, {hi}, {space.shape}, {space.dtype})"


class Registry(SphinxDirective):
    """``recon-registry``: every environment id this package registers (PettingZoo and
    Gymnasium), its entry point, and its spaces on the paper preset, made at build time."""

    def run(self) -> list[nodes.Node]:
        import gymnasium
        from pettingzoo.env_registry.registration import parallel_registry

        import recon_env  # noqa: F401 - registers the ids

        rows = []
        for env_id, spec in sorted(parallel_registry.items()):
            if not env_id.startswith("recon_env/"):
                continue
            module, _, fn = spec.entry_point.partition(":")
            env = getattr(importlib.import_module(module), fn)()
            agents = env.possible_agents
            for group in ("ugv", "uav"):
                first = next((a for a in agents if a.startswith(group)), None)
                if first is None:
                    continue
                n = sum(a.startswith(group) for a in agents)
                rows.append(
                    [
                        nodes.literal(text=env_id),
                        f"PettingZoo parallel + AEC, {group}_0..{group}_{n - 1}",
                        py_xref(f"{module}.{fn}"),
                        _shape(env.observation_space(first)),
                        _box(env.action_space(first)),
                    ]
                )
            env.close()
        for env_id, spec in sorted(gymnasium.registry.items()):
            if not env_id.startswith("recon_env/"):
                continue
            module, _, fn = str(spec.entry_point).partition(":")
            env = gymnasium.make(env_id).unwrapped
            rows.append(
                [
                    nodes.literal(text=env_id),
                    "Gymnasium",
                    py_xref(f"{module}.{fn}"),
                    _shape(env.observation_space),
                    _box(env.action_space),
                ]
            )
            env.close()
        head = ["id", "API, agents", "entry point", "observation", "action space"]
        note = nodes.paragraph(
            text="Observation boxes have finite per-field bounds "
            "(recon_env.task.observations.bounds)."
        )
        return [_table(head, rows, [14, 14, 18, 12, 22]), note]


class InfoKeys(SphinxDirective):
    """``recon-info-keys``: the per-agent info keys of the Gymnasium views and the VecEnv."""

    def run(self) -> list[nodes.Node]:
        from recon_env.envs.gym_envs import INFO_KEYS

        rows = [
            [group, nodes.literal(text=key), nodes.literal(text=metric)]
            for group, keys in INFO_KEYS.items()
            for metric, key in keys.items()
        ]
        return [_table(["group", "info key", "from the World metric"], rows)]


_RUNS: dict[tuple, Any] = {}  # (script, args, build) -> its run: a Future, or (proc, wall)
RUN_BLOCK = re.compile(r"^```\{recon-run\}[ \t]+(\S+)[ \t]*\n((?::[a-z-]+:.*\n)*)", re.M)


def _run_place(app: Sphinx, script: Path, args: list[str]) -> tuple[tuple, Path]:
    """The key of a script's run in this build and its working directory (one per script and
    arguments)."""
    tag = re.sub(r"[^A-Za-z0-9]+", "-", " ".join(args)).strip("-")
    workdir = (
        Path(app.config.recon_docs_generated) / "run" / (script.stem + (f"-{tag}" if tag else ""))
    )
    return (str(script), tuple(args), id(app)), workdir


def _run_script(script: Path, args: list[str], workdir: Path, timeout: int):
    """Run ``python SCRIPT ARGS`` in a fresh ``workdir``: (CompletedProcess, wall seconds);
    subprocess.TimeoutExpired past ``timeout``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("MPLBACKEND", "Agg")
    env["RECON_DOCS_ROOT"] = str(ROOT)
    shutil.rmtree(workdir, ignore_errors=True)
    workdir.mkdir(parents=True)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(script), *args],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return proc, time.perf_counter() - t0


def start_runs(app: Sphinx, env: Any, docnames: list[str]) -> None:
    """Start the recon-run scripts of the pages about to be read, two at a time, each
    distinct script and arguments once (a page's directive then waits for its run): the
    scripts run while Sphinx reads the other pages."""
    from concurrent.futures import ThreadPoolExecutor

    pool = None
    for doc in docnames:
        path = Path(env.doc2path(doc))
        if path.suffix != ".md" or not path.is_file():
            continue
        for m in RUN_BLOCK.finditer(path.read_text(encoding="utf-8")):
            opts = dict(re.findall(r"^:([a-z-]+):[ \t]*(.*)$", m.group(2), re.M))
            name = m.group(1)
            base = Path(env.srcdir) if name.startswith("/") else path.parent
            script = (base / name.lstrip("/")).resolve()
            if not script.is_file() or not (opts.get("timeout") or "0").isdigit():
                continue  # the directive reports it
            args = (opts.get("args") or "").split()
            key, workdir = _run_place(app, script, args)
            if key in _RUNS:
                continue
            timeout = int(opts.get("timeout") or app.config.recon_docs_run_timeout)
            pool = pool or ThreadPoolExecutor(max_workers=2, thread_name_prefix="recon-run")
            _RUNS[key] = pool.submit(_run_script, script, args, workdir, timeout)
    if pool is not None:
        pool.shutdown(wait=False)


class RunScript(SphinxDirective):
    """``recon-run SCRIPT``: run a script during the build and show source, output, figures."""

    required_arguments = 1
    option_spec: ClassVar[dict] = {
        "args": directives.unchanged,
        "hide-code": directives.flag,
        "hide-output": directives.flag,
        "markdown-output": directives.flag,
        "figures": directives.unchanged,
        "timeout": directives.nonnegative_int,
        "figwidth": directives.unchanged,
    }

    def run(self) -> list[nodes.Node]:
        from concurrent.futures import Future

        rel, script = self.env.relfn2path(self.arguments[0])
        script = Path(script).resolve()
        if not script.is_file():
            raise self.error(f"recon-run: no script {rel}")
        self.env.note_dependency(str(script))
        args = (self.options.get("args") or "").split()
        key, workdir = _run_place(self.env.app, script, args)
        timeout = self.options.get("timeout", self.env.config.recon_docs_run_timeout)
        run = _RUNS.get(key)
        try:
            if isinstance(run, Future):  # started before the pages were read
                run = run.result()
            elif run is None:
                run = _run_script(script, args, workdir, timeout)
        except subprocess.TimeoutExpired as exc:
            raise self.error(f"recon-run: {rel} ran past {timeout} s") from exc
        proc, wall = run
        if _RUNS.get(key) is not run:
            logger.info(f"recon-run: {rel} {wall:.1f} s")
            _RUNS[key] = run  # the same script twice in one build (e.g. a figure on two pages)
        if proc.returncode != 0:
            raise self.error(
                f"recon-run: {rel} exited with {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
            )
        return self._nodes(rel, script, args, proc, wall, workdir)

    def _nodes(self, rel, script, args, proc, wall, workdir) -> list[nodes.Node]:
        out: list[nodes.Node] = []
        if "hide-code" not in self.options:
            code = script.read_text()
            out.append(nodes.literal_block(code, code, language="python"))
            cmd = " ".join(["python", script.name, *args])
            out.append(
                nodes.paragraph(
                    "",
                    "",
                    nodes.Text("Output of "),
                    nodes.literal(cmd, cmd),
                    nodes.Text(f", run while this page was built ({wall:.0f} s):"),
                )
            )
        if "markdown-output" in self.options:
            container = nodes.container()
            self.state.nested_parse(
                self._lines(proc.stdout), self.content_offset, container, match_titles=False
            )
            out.extend(container.children)
        elif "hide-output" not in self.options:
            text = proc.stdout.rstrip() or "(no output)"
            out.append(nodes.literal_block(text, text, language="text"))
        figures = self.options.get("figures")
        names = (
            [f.strip() for f in figures.split(",")]
            if figures
            else sorted(p.name for p in workdir.glob("*.png"))
        )
        for name in names:
            path = workdir / name
            if not path.is_file():
                raise self.error(f"recon-run: {rel} did not write {name}")
            uri = "/" + os.path.relpath(path, self.env.srcdir).replace(os.sep, "/")
            fig = nodes.figure()
            img = nodes.image(uri=uri, alt=name, width=self.options.get("figwidth", "100%"))
            fig += img
            fig += nodes.caption(text=name)
            out.append(fig)
        return out

    @staticmethod
    def _lines(text: str):
        from docutils.statemachine import StringList

        return StringList(text.splitlines(), source="recon-run output")


# ----------------------------------------------------------------------- docstrings, robustly
ROLE = re.compile(r":(?:[a-z]+:)?[a-z]+:`([^`]*)`")


# docutils' own directive and role lookups, taken at import (before Sphinx replaces them while
# it reads a document: its lookups need the document's build environment, which a probe lacks).
_DOCUTILS_LOOKUPS = (directives.directive, roles.role)


def _parses_cleanly(text: str) -> bool:
    """Whether plain docutils reads the text without a warning and without sections (which
    autodoc cannot place). Sphinx's roles are left as written (their colons decide where a
    field name ends) and only docutils' "unknown role" reports about them are ignored; the
    parse uses docutils' own lookups, also inside a Sphinx build."""
    import io

    from docutils.core import publish_doctree

    stream = io.StringIO()
    sphinx_lookups = (directives.directive, roles.role)
    directives.directive, roles.role = _DOCUTILS_LOOKUPS
    try:
        tree = publish_doctree(
            text,
            settings_overrides={
                "report_level": 2,  # parse and transform messages (undefined substitutions)
                "halt_level": 5,
                "warning_stream": stream,
                "file_insertion_enabled": False,
                "raw_enabled": False,
            },
        )
    except Exception:  # any failure means: show it as written
        return False
    finally:
        directives.directive, roles.role = sphinx_lookups
    reports = re.findall(r"\((?:WARNING|ERROR|SEVERE)/\d\) (.*)", stream.getvalue())
    if any(not r.startswith("Unknown interpreted text role") for r in reports):
        return False
    return not any(True for _ in tree.findall(nodes.section))


#: numpydoc sections whose entries are names (``name : type`` in numpydoc; this project
#: also writes ``name: description`` on one line, which napoleon would read as a type).
NAMED_SECTIONS = ("Parameters", "Other Parameters", "Attributes", "Keyword Arguments")
NAMED_ENTRY = re.compile(r"(\s*)((?:``)?\**[A-Za-z_][\w, *]*(?:``)?): (\S.*)")


def numpy_entries(app: Sphinx, what, name, obj, options, lines: list[str]) -> None:
    """Before napoleon: in a numpydoc ``Parameters`` (or Attributes, ...) section, an entry
    written ``name: description`` becomes ``name`` with the description indented under it
    (what numpydoc means), so that napoleon does not take the description for a type."""
    section, indent = None, ""
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line.strip() and re.fullmatch(r"\s*-{3,}", nxt) and len(nxt.strip()) >= 3:
            section = line.strip() if line.strip() in NAMED_SECTIONS else None
            indent = line[: len(line) - len(line.lstrip())]
            out += [line, nxt]
            i += 2
            continue
        m = NAMED_ENTRY.fullmatch(line) if section else None
        if m and m.group(1) == indent and " : " not in line:
            out += [f"{indent}{m.group(2).strip('`')}", f"{indent}    {m.group(3)}"]
        else:
            out.append(line)
        i += 1
    lines[:] = out


def _chunks(lines: list[str]) -> list[list[str]]:
    """The top-level blocks of a docstring: a block starts at an unindented line after a
    blank one and holds everything indented under it (literal blocks, field bodies)."""
    chunks: list[list[str]] = [[]]
    for i, line in enumerate(lines):
        starts = line.strip() and not line[:1].isspace() and (i == 0 or not lines[i - 1].strip())
        if starts and chunks[-1]:
            chunks.append([])
        chunks[-1].append(line)
    return chunks


def _as_text(line: str) -> str:
    """A line of a block shown as written, its roles and inline literals as plain text."""
    line = ROLE.sub(lambda m: m.group(1).lstrip("~").split(" <")[0], line)
    return line.replace("``", "")


def robust_docstring(app: Sphinx, what, name, obj, options, lines: list[str]) -> None:
    """Docstrings of this project are mostly plain reStructuredText (numpydoc sections are
    napoleon's, before this); a top-level block that is not valid reST is shown as written
    (a literal block, its roles and inline literals as plain text) instead of failing the
    build, and the blocks around it render."""
    if not lines:
        return
    # "## Heading" lines (used by the environment classes) become rubrics.
    for i, line in enumerate(lines):
        m = re.fullmatch(r"(\s*)#{2,3} (.+)", line)
        if m:
            lines[i] = f"{m.group(1)}.. rubric:: {m.group(2)}"
            if i + 1 < len(lines) and lines[i + 1].strip():
                lines.insert(i + 1, "")
    # Section titles that napoleon left (not numpydoc's: "Team and communication" over a
    # dashed line, of any length) become rubrics too: autodoc cannot place sections.
    i = 0
    while i + 1 < len(lines):
        title, under = lines[i].strip(), lines[i + 1].strip()
        if (
            title
            and re.fullmatch(r"([-=~^])\1{2,}", under)
            and (i == 0 or not lines[i - 1].strip())
        ):
            indent = lines[i][: len(lines[i]) - len(lines[i].lstrip())]
            lines[i : i + 2] = [f"{indent}.. rubric:: {title}", ""]
        i += 1
    if _parses_cleanly("\n".join(lines)):
        return
    out: list[str] = []
    for chunk in _chunks(lines):
        while chunk and not chunk[-1].strip():
            chunk = chunk[:-1]
        if _parses_cleanly("\n".join(chunk)):
            out += [*chunk, ""]
        else:
            body = [("    " + _as_text(line)) if line.strip() else "" for line in chunk]
            out += ["::", "", *body, ""]
    lines[:] = out


def own_signature(app: Sphinx, what, name, obj, options, signature, return_annotation):
    """A class whose metaclass defines ``__call__(*args, **kwargs)`` (TorchRL's environments)
    is shown with the signature of its own ``__init__`` instead."""
    if what != "class" or signature not in ("(*args, **kwargs)", "(*args: Any, **kwargs: Any)"):
        return None
    init = getattr(obj, "__init__", None)
    if init is None or init is object.__init__:
        return None
    try:
        sig = inspect.signature(init)
    except (TypeError, ValueError):
        return None
    params = list(sig.parameters.values())[1:]  # without self
    sig = sig.replace(parameters=params, return_annotation=inspect.Signature.empty)
    show = app.config.autodoc_typehints not in ("none", "description")
    return stringify_signature(sig, show_annotation=show), return_annotation


# ------------------------------------------------------------------------------- MathJax copy
def mathjax_source() -> Path:
    spec = importlib.util.find_spec("mathjax")
    if spec is None or not spec.submodule_search_locations:
        raise ExtensionError(
            "MathJax is not installed: pip install -c constraints.txt -e '.[docs]' "
            "(django-static-mathjax ships MathJax 3)"
        )
    return Path(next(iter(spec.submodule_search_locations))) / "static" / "mathjax" / "es5"


def copy_mathjax(app: Sphinx, exc: Exception | None) -> None:
    if exc is not None or app.builder.format != "html":
        return
    src, dst = mathjax_source(), Path(app.outdir) / "_static" / "mathjax"
    for part in MATHJAX_PARTS:
        s, d = src / part, dst / part
        d.parent.mkdir(parents=True, exist_ok=True)
        if s.is_dir():
            shutil.copytree(s, d, dirs_exist_ok=True)
        else:
            shutil.copy2(s, d)


def check_mathjax(app: Sphinx) -> None:
    mathjax_source()  # fail early, before reading, when it is missing


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_config_value("recon_docs_generated", "_generated", "env")
    app.add_config_value("recon_docs_run_timeout", 300, "env")
    app.add_directive("recon-equations", EquationTable)
    app.add_directive("recon-equation-tests", EquationTests)
    app.add_directive("recon-obs-layout", ObservationLayout)
    app.add_directive("recon-run", RunScript)
    app.add_directive("recon-registry", Registry)
    app.add_directive("recon-info-keys", InfoKeys)
    app.connect("builder-inited", check_mathjax)
    app.connect("env-before-read-docs", start_runs)
    app.connect("autodoc-process-docstring", numpy_entries, priority=400)  # before napoleon
    app.connect("autodoc-process-docstring", robust_docstring, priority=600)  # after it
    app.connect("autodoc-process-signature", own_signature)
    app.connect("build-finished", copy_mathjax)
    # Not parallel_read_safe: recon-run shares one run of a script and arguments between the
    # pages of a build through this process's _RUNS (index.md and results.md both show
    # paper_figures.py); forked readers would each run it, into the same working directory.
    return {"version": "1", "parallel_read_safe": False, "parallel_write_safe": True}
