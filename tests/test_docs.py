"""The documentation site: it builds with no warning (tutorials and figure scripts run during
the build), the generated tables say what the code says, no page links out of the repository,
and the pages work in a real headless browser."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# the build runs docs/tutorials/ray_benchmark.py, which starts a Ray instance of 2 CPUs: one
# Ray test at a time (tests/conftest.py), so that no two instances compete for the cores
pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    for mod in ("sphinx", "myst_parser", "furo", "mathjax"):
        pytest.importorskip(mod, reason="the docs extra is not installed (make test installs it)")
    out = tmp_path_factory.mktemp("docs") / "html"
    done = subprocess.run(
        [sys.executable, "-m", "sphinx", "-b", "html", "-W", "--keep-going", "-q", "docs", out],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "WARNING" not in done.stderr and "ERROR" not in done.stderr, done.stderr
    return out


def read(site: Path, page: str) -> str:
    return (site / page).read_text(encoding="utf-8")


@pytest.mark.slow
def test_pages_exist(site):
    for page in (
        "index.html",
        "getting-started.html",
        "model.html",
        "model-tests.html",
        "environments.html",
        "faults.html",
        "performance.html",
        "results.html",
        "api.html",
        "tutorials/hooks.html",
        "tutorials/train_uav.html",
        "tutorials/faults_benchmark.html",
        "tutorials/ray.html",
        "_api/recon_env.html",
        "_api/baselines.html",
        "_api/training.html",
        "_static/mathjax/tex-chtml.js",
    ):
        assert (site / page).is_file(), page


@pytest.mark.slow
def test_equation_table_links_every_label_to_code_and_tests(site):
    html = read(site, "model.html")
    table = html[html.index("recon-generated") :]
    table = table[: table.index("</table>")]
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", table, flags=re.S)[1:]
    labels = {}
    for row in rows:
        label = re.search(r'href="#(eq-[a-z0-9-]+)">([^<]+)<', row)
        assert label, row
        labels[label.group(2)] = label.group(1)
        # the kernel: a resolved link to its API page
        assert re.search(r'href="_api/recon_env[^"]*#recon_env\.', row), row
    expected = {f"M{i}" for i in range(1, 17) if i != 15} | {f"F{i}" for i in range(1, 7)}
    try:
        from recon_env.sim.equation_table import EQUATIONS
    except ImportError:  # the fallback table (a scan of docstrings) finds most labels
        assert len(set(labels) & expected) >= 12, sorted(labels)
    else:
        assert expected <= set(labels), sorted(expected - set(labels))
        assert set(labels) == {e.label for e in EQUATIONS}
    for label, anchor in labels.items():  # each label's link has its target on the page
        assert f'id="{anchor}"' in html, label
    # each cited test links to its source on the tests page, and that page holds it
    tests_page = read(site, "model-tests.html")
    cited = set(re.findall(r'href="model-tests.html#(test-[a-z0-9-]+)"', table))
    assert cited
    for anchor in cited:
        assert f'id="{anchor}"' in tests_page, anchor


@pytest.mark.slow
def test_observation_layouts_are_generated_from_the_code(site):
    from recon_env import ReconConfig
    from recon_env.task.observations import UAV_FIELDS, UGV_FIELDS, uav_layout, ugv_layout

    html = read(site, "environments.html")
    for name, *_ in UGV_FIELDS + UAV_FIELDS:
        assert f'<code class="docutils literal notranslate"><span class="pre">{name}' in html
    for lay in (ugv_layout(ReconConfig.paper()), uav_layout(ReconConfig.paper())):
        for s in lay.values():
            assert f"[{s.start}:{s.stop}]" in html
    assert "recon_env/Recon-v0" in html and "recon_env/UAVOrbit-v0" in html


@pytest.mark.slow
def test_no_page_links_out_of_the_repository(site):
    outside = re.compile(r'(?:href|src)="(?:https?:)?//[^"]*"')
    found = {}
    for page in site.rglob("*.html"):
        hits = outside.findall(page.read_text(encoding="utf-8"))
        if hits:
            found[str(page.relative_to(site))] = hits[:3]
    assert not found, found


@pytest.mark.slow
def test_tutorials_ran_during_the_build(site):
    html = read(site, "tutorials/hooks.html")
    assert "returns under the custom reward" in html
    html = read(site, "tutorials/train_uav.html")
    assert "trained for" in html
    html = read(site, "results.html")
    assert "Command: " in html and "bars_uav.png" in html


@pytest.mark.slow
def test_pages_in_a_headless_browser(site):
    sys.path.insert(0, str(ROOT / "docs"))
    import check_browser

    if check_browser.find_chromium() is None:
        pytest.skip("Chromium is not installed (make docs-deps installs Debian's chromium)")
    pytest.importorskip("playwright", reason="the docs extra is not installed")
    shots = ROOT / "out" / "docs" / "screenshots"
    problems = check_browser.check(site, shots, check_browser.find_chromium())
    assert not problems, problems
    for page in check_browser.PAGES:
        assert (shots / (page.replace("/", "_") + ".png")).stat().st_size > 10_000


# ------------------------------------------------------------------------------ the README
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_readme_is_a_front_page_linking_only_inside_the_repository():
    assert len(README.encode()) <= 11_500  # a front page: what set-up installs, then links
    links = re.findall(r"\]\(([^)]+)\)", README)
    assert links
    for link in links:
        assert "://" not in link and not link.startswith(".."), link
        assert (ROOT / link.split("#")[0]).exists(), link


def test_readme_headline_table_is_the_committed_benchmark():
    sys.path.insert(0, str(ROOT / "docs" / "results"))
    import make_results

    run = json.loads((ROOT / "docs/results/benchmark_uav.json").read_text())
    assert make_results.headline(run) in README


def test_the_learned_page_figure_flies_policies_as_the_benchmark_does():
    """docs/results/learned.py's radius-error curves (the figure of the learned page) from the
    policies as ``recon-env benchmark`` flies them: with one seed, each curve is the
    benchmark's time series of that seed (the mean over UAVs of |radius error|)."""
    sys.path.insert(0, str(ROOT / "docs" / "results"))
    import learned

    from recon_env.eval.benchmark import run_benchmark

    specs = ["analytic", "uav-robust+shield"]
    t, curves = learned.radius_error_curves(specs, "latency-2", [1000])
    bench = run_benchmark(
        {s: s for s in specs}, seeds=[1000], scenarios=["latency-2"], progress=False,
        plots=False, stats=False,
    )  # fmt: skip
    for spec in specs:
        np.testing.assert_array_equal(
            curves[spec], bench.timeseries["latency-2"][spec]["uav_radius_error"]
        )
    assert len(t) == len(curves["analytic"]) and not np.array_equal(*curves.values())


def test_readme_layout_names_every_module_outside_the_layers():
    # recon_env's floors and their modules: tests/test_layers.py
    layout = README[README.index("## Layout") :]
    for package in ("baselines", "training"):
        assert f"{package}/" in layout
        for path in sorted((ROOT / package).iterdir()):
            name = path.stem
            if name.startswith("_") or path.suffix not in (".py", "") or name == "configs":
                continue
            if name == "pretrained" or not (
                path.suffix == ".py" or (path / "__init__.py").exists()
            ):
                continue
            assert re.search(rf"\b{name}\b", layout), f"{package}/{path.name} is not in the layout"


@pytest.mark.slow
def test_getting_started_python_blocks_run(capsys):
    page = ROOT / "docs" / "getting-started.md"
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
    assert len(blocks) >= 2
    for code in blocks:
        exec(compile(code, str(page), "exec"), {})
    out = capsys.readouterr().out
    assert "uav_0" in out and out.strip().splitlines()[-1].isdigit()


RAW_REST = (
    ":class:",
    ":meth:",
    ":func:",
    ":data:",
    ":attr:",
    ":mod:",
    ":param",
    "``",
    "----------",
)


@pytest.mark.slow
def test_api_pages_render_docstrings(site):
    """No docstring shows its reST source: roles, inline literals and numpydoc section
    underlines are rendered (napoleon and recon_docs) on every API page."""
    pages = sorted((site / "_api").glob("*.html"))
    assert len(pages) > 40
    for page in pages:
        text = page.read_text(encoding="utf-8")
        for raw in RAW_REST:
            assert raw not in text, f"{page.name}: {raw!r} shown as written"
    for name in ("sim.core", "envs.gym_envs", "envs.sb3", "policies.shield", "task.team",
                 "envs.torchrl"):  # fmt: skip
        html = read(site, f"_api/recon_env.{name}.html")
        assert 'class="field-list' in html or "rubric" in html, name  # sections rendered


@pytest.mark.slow
def test_api_signatures_are_the_constructors(site):
    html = read(site, "_api/recon_env.envs.torchrl.html")
    sig = re.search(r'id="recon_env.envs.torchrl.ReconTorchRLEnv">(.*?)</dt>', html, flags=re.S)
    text = re.sub(r"<[^>]+>", "", sig.group(1))
    assert "n_envs=1" in text and "**fields" in text and "*args" not in text, text


def test_recon_run_scripts_start_once_per_script_and_arguments(tmp_path):
    """The build starts each distinct (script, arguments) of the pages once, before reading
    them (a script on two pages runs once); paths are the page's (``/`` from the source
    folder); a missing script or a bad timeout is left to the directive to report."""
    import types

    sys.path.insert(0, str(ROOT / "docs" / "_ext"))
    import recon_docs

    src = tmp_path / "src"
    (src / "sub").mkdir(parents=True)
    count = tmp_path / "count.txt"
    script = f"import sys\nopen({str(count)!r}, 'a').write('x')\nprint(' '.join(sys.argv[1:]))\n"
    (src / "sub" / "s.py").write_text(script)
    block = "```{{recon-run}} {}\n{}:hide-code:\n```\n"
    (src / "sub" / "a.md").write_text(
        block.format("s.py", ":args: one  +=..\n")
        + block.format("s.py", "")
        + block.format("missing.py", "")
        + block.format("s.py", ":timeout: soon\n:args: bad\n")
    )
    (src / "b.md").write_text(block.format("/sub/s.py", ":args: one  +=..\n"))
    app = types.SimpleNamespace(
        config=types.SimpleNamespace(
            recon_docs_generated=str(tmp_path / "gen"), recon_docs_run_timeout=60
        )
    )
    env = types.SimpleNamespace(srcdir=str(src), doc2path=lambda d: str(src / f"{d}.md"))
    before = set(recon_docs._RUNS)
    try:
        recon_docs.start_runs(app, env, ["sub/a", "b", "nothing"])
        new = {k: v for k, v in recon_docs._RUNS.items() if k not in before}
        path = str((src / "sub" / "s.py").resolve())
        assert set(new) == {(path, ("one", "+=.."), id(app)), (path, (), id(app))}
        outs = sorted(run.result()[0].stdout for run in new.values())
        assert outs == ["\n", "one +=..\n"]
        assert count.read_text() == "xx"  # the script of two pages ran once
        dirs = sorted(p.name for p in (tmp_path / "gen" / "run").iterdir())
        assert dirs == ["s", "s-one"]
    finally:
        for k in set(recon_docs._RUNS) - before:
            del recon_docs._RUNS[k]


def test_docstring_pipeline_cases():
    """recon_docs' docstring handlers on hand cases (no build needed)."""
    pytest.importorskip("sphinx", reason="the docs extra is not installed")
    sys.path.insert(0, str(ROOT / "docs" / "_ext"))
    import recon_docs
    from sphinx.ext.napoleon import Config
    from sphinx.ext.napoleon.docstring import NumpyDocstring

    doc = ["Summary.", "", "Parameters", "----------", "n_envs: how many.",
           "seed : int", "    base seed.", "``**fields``: more, see :class:`X`."]  # fmt: skip
    recon_docs.numpy_entries(None, "class", "x", None, None, doc)
    assert doc[4:6] == ["n_envs", "    how many."] and doc[6] == "seed : int"
    assert doc[8:10] == ["**fields", "    more, see :class:`X`."]
    text = str(NumpyDocstring(doc, Config(napoleon_google_docstring=False)))
    assert ":param n_envs: how many." in text and "----------" not in text
    # a section title napoleon does not know becomes a rubric, whatever its underline length
    lines = ["Intro.", "", "Team and radio", "------", "body text"]
    recon_docs.robust_docstring(None, "class", "x", None, None, lines)
    assert lines[2] == ".. rubric:: Team and radio" and "------" not in lines
    # an invalid block is shown as written, its roles as plain text; the valid one renders
    lines = ["Fine :class:`A` text.", "", "Broken:", "    indented", "  unindent ``x``"]
    recon_docs.robust_docstring(None, "class", "x", None, None, lines)
    assert lines[0] == "Fine :class:`A` text." and "::" in lines
    assert not any("``" in ln for ln in lines[2:])
    assert recon_docs._parses_cleanly(":param a: see :meth:`f`")
    assert not recon_docs._parses_cleanly("Intro.\n\nTitle\n=====\n\nbody")
    assert not recon_docs._parses_cleanly("the |radius error| of M16")  # no substitution
    # inside a build Sphinx replaces docutils' lookups with ones that need its environment:
    # the probe still uses docutils' own (a field name that holds a role stays one field)
    from docutils.parsers.rst import directives, roles

    def needs_env(*args, **kwargs):
        raise AttributeError("'Values' object has no attribute 'env'")

    saved = directives.directive, roles.role
    directives.directive, roles.role = needs_env, needs_env
    try:
        assert recon_docs._parses_cleanly(":param a: see :meth:`f`\n\n.. note:: n")
        assert not recon_docs._parses_cleanly(":param a: x\n  :meth:`f`: y\nz")
    finally:
        directives.directive, roles.role = saved

    class Meta(type):
        def __call__(cls, *args, **kwargs):
            return super().__call__(*args, **kwargs)

    class Env(metaclass=Meta):
        def __init__(self, n_envs: int = 1, *, device: str = "cpu", **fields) -> None:
            pass

    class App:
        class config:
            autodoc_typehints = "description"

    sig, _ = recon_docs.own_signature(App, "class", "Env", Env, {}, "(*args, **kwargs)", None)
    assert sig == "(n_envs=1, *, device='cpu', **fields)"
    assert recon_docs.own_signature(App, "class", "E", Env, {}, "(a, b)", None) is None
    assert (
        recon_docs.own_signature(App, "function", "f", len, {}, "(*args, **kwargs)", None) is None
    )
