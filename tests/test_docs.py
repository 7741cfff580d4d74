"""The documentation site: every public name has a docstring, and ``mkdocs build --strict`` passes.

The site (``mkdocs.yml``) is the README split into pages, the topic pages in ``docs/`` and an
API reference generated from ``__all__`` (``docs/hooks/pages.py``). Strict mode turns every
warning into a failure: a broken link or anchor, a docstring griffe cannot parse.
"""

import functools
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HOOKS = ROOT / "docs" / "hooks"
PACKAGES = ("atmos", "atmos.internal", "fitting")


def _require_docs_tools() -> None:
    """Skip where the site's tools are not installed, except in CI, where that is a failure."""
    if all(importlib.util.find_spec(name) is not None for name in ("mkdocs", "material", "mkdocstrings_handlers", "griffe")):
        return
    if os.environ.get("CI") == "true":
        pytest.fail("mkdocs, mkdocs-material and mkdocstrings[python] are dev extras: CI must have them")
    pytest.skip("the docs tools are not installed (pip install -e '.[dev]')")


def _load_hook(name: str):
    spec = importlib.util.spec_from_file_location(f"_docs_hook_{name}", HOOKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@functools.cache
def _exported_objects() -> dict[str, object]:
    """Every name of the three ``__all__`` lists → the griffe object it resolves to, loaded as
    the site loads it (numpy docstrings, ``#:`` comments read as attribute docstrings)."""
    _require_docs_tools()
    import griffe

    extensions = griffe.load_extensions(f"{HOOKS / 'comment_docstrings.py'}:CommentDocstrings")
    loader = griffe.GriffeLoader(search_paths=[str(ROOT)], docstring_parser="numpy", extensions=extensions)
    packages = {name: loader.load(name) for name in ("atmos", "fitting")}
    loader.resolve_aliases(implicit=False, external=False)
    objects = {}
    for package in PACKAGES:
        top, _, rest = package.partition(".")
        module = packages[top][rest] if rest else packages[top]
        assert module.exports, f"{package} has no __all__"
        for name in map(str, module.exports):
            objects[f"{package}.{name}"] = module[name].final_target
    return objects


def test_every_public_name_has_a_docstring():
    """Functions, classes and constants alike: a constant's docstring is the ``#:`` comment
    above its assignment or a string literal after it."""
    objects = _exported_objects()
    assert len(objects) > 80  # the three lists were found and read
    missing = sorted(
        f"{name} ({obj.relative_filepath}:{obj.lineno})"
        for name, obj in objects.items()
        if not (obj.docstring and obj.docstring.value.strip())
    )
    assert not missing, "public names without a docstring:\n" + "\n".join(missing)


def test_comment_docstrings_read_the_comment_block_above_an_assignment():
    """The extension takes the contiguous ``#:`` lines ending right above the assignment."""
    objects = _exported_objects()
    losses = objects["fitting.LOSSES"].docstring.value
    assert losses.startswith("The robust losses a fit accepts")
    assert "#:" not in objects["atmos.PROJECTIONS"].docstring.value


def test_a_class_built_at_import_is_documented_as_that_class():
    """``Atmosphere = _make_atmosphere_class()`` shows as the class help() shows: its
    schema-generated docstring naming every parameter, and its public methods."""
    import atmos

    documented = _exported_objects()["atmos.Atmosphere"]
    assert documented.is_class
    assert all(f"{key} :" in documented.docstring.value for key in atmos.PARAMETER_KEYS)
    assert {"from_dict", "from_preset", "replace", "to_dict", "to_json"} <= set(documented.members)


def test_readme_splits_at_its_level_two_headings_outside_code():
    """One page per ``## `` heading in order, the introduction first; a ``## `` inside fenced code
    is not a heading; deeper headings move up one level with their section."""
    _require_docs_tools()
    pages = _load_hook("pages")
    text = "# Title\n\nintro\n\n## First part\n\n```sh\n## not a heading\n```\n\n### Detail\n\n## Second\n\nend\n"
    sections = pages.split_readme(text)
    assert [(s.uri, s.title) for s in sections] == [
        ("index.md", "Title"),
        ("first-part.md", "First part"),
        ("second.md", "Second"),
    ]
    assert sections[1].text.startswith("# First part\n")
    assert "## not a heading" in sections[1].text and "\n## Detail\n" in sections[1].text
    real = pages.split_readme(pages.README.read_text(encoding="utf-8"))
    assert [s.title for s in real[1:]] == [
        line[3:].strip() for line in pages.README.read_text(encoding="utf-8").splitlines() if line.startswith("## ")
    ]


def test_readme_links_are_rewritten_for_the_site():
    """Topic pages and pictures lose ``docs/`` (a bare path as text becomes the page's title),
    anchors point at the page holding the heading, repository files become code spans, and a
    path that does not exist stays a link (so the strict build reports it)."""
    _require_docs_tools()
    pages = _load_hook("pages")
    anchors = {"many-images": "many-images.md", "fitting": "fitting.md"}
    text = (
        "[docs/glsl.md](docs/glsl.md#targets) ![a picture](docs/examples.png) [Many images](#many-images) "
        "[here](#fitting) [`atmos/glsl/atmosphere.glsl`](atmos/glsl/atmosphere.glsl) [the examples](examples/) "
        "[gone](examples/no_such_file.py) [web](https://example.org/x.md)\n```\n[in code](docs/glsl.md)\n```\n"
    )
    rewritten = pages.rewrite_links(text, pages.README, "fitting.md", anchors)
    assert "[GLSL export and the headless GLSL backend](glsl.md#targets)" in rewritten  # the page's title
    assert "![a picture](examples.png)" in rewritten
    assert "[Many images](many-images.md#many-images)" in rewritten
    assert "[here](#fitting)" in rewritten
    assert "`atmos/glsl/atmosphere.glsl`" in rewritten and "](atmos/glsl" not in rewritten
    assert "the examples (`examples/`)" in rewritten
    assert "[gone](examples/no_such_file.py)" in rewritten
    assert "[web](https://example.org/x.md)" in rewritten
    assert "[in code](docs/glsl.md)" in rewritten
    topic = pages.rewrite_links(
        "[atmos/glsl/realtime.glsl](../atmos/glsl/realtime.glsl)", pages.DOCS / "glsl.md", "glsl.md", anchors
    )
    assert topic == "`atmos/glsl/realtime.glsl`"
    to_readme = pages.rewrite_links(
        "[the fit](../README.md#fitting) [top](#targets)", pages.DOCS / "glsl.md", "glsl.md", anchors
    )
    assert to_readme == "[the fit](fitting.md#fitting) [top](#targets)"


@pytest.mark.slow
def test_mkdocs_build_strict_passes(tmp_path):
    """The whole site builds with every warning an error, and each API page has an entry for
    every name of its package's ``__all__``."""
    _require_docs_tools()
    site = tmp_path / "site"
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    run = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    for package, page in (("atmos", "atmos"), ("atmos.internal", "internal"), ("fitting", "fitting")):
        html = (site / "api" / page / "index.html").read_text(encoding="utf-8")
        names = [name.removeprefix(package + ".") for name in _exported_objects() if name.rpartition(".")[0] == package]
        absent = [name for name in names if f'id="{package}.{name}"' not in html]
        assert not absent, f"api/{page}: no entry for {absent}"
    assert (site / "fitting-real-images" / "index.html").exists()  # a README section is a page
