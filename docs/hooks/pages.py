"""mkdocs hook: the README's sections and the API reference as pages, written at build time.

README.md stays the single source of the guide: it is split at its ``## `` headings (outside
fenced code) into one page each, its introduction becoming the home page, and its links are
rewritten for the site:

- ``docs/X`` (a topic page or a picture) becomes ``X``, and a link whose text is just that
  path (``[docs/glsl.md](docs/glsl.md)``) shows the page's title instead;
- ``#anchor`` becomes a link to the page that now holds that heading;
- a repository file outside ``docs/`` (``atmos/glsl/atmosphere.glsl``, ``examples/``) becomes a
  code span naming its path, since the site does not publish source files;
- a link to a path that does not exist is left as it is, so ``mkdocs build --strict`` fails on it.

The topic pages in ``docs/`` get the same treatment for their ``../`` links. The API pages list
what each package's ``__all__`` exports (read statically by griffe, like mkdocstrings), so a new
public name appears on the site without editing the docs.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from markdown.extensions.toc import slugify
from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
README = ROOT / "README.md"


@dataclass(frozen=True)
class ApiPage:
    """One API reference page: the package documented and how the page introduces it."""

    package: str
    uri: str
    title: str
    intro: str


API_PAGES = (
    ApiPage("atmos", "api/atmos.md", "atmos", "The public API: everything `atmos.__all__` exports."),
    ApiPage(
        "atmos.internal",
        "api/internal.md",
        "atmos.internal",
        '!!! warning "Semi-public"\n'
        "    For atmos's sibling package `fitting`, the benchmarks and the tests: like\n"
        "    `equinox.internal`, these names carry **no stability promise** beyond this repository.",
    ),
    ApiPage(
        "fitting",
        "api/fitting.md",
        "fitting",
        "Fitting atmosphere parameters to images: everything `fitting.__all__` exports.",
    ),
)

#: A markdown link or image: ``[text](target)`` / ``![alt](target)``; the target has no spaces.
_LINK = re.compile(r"(?P<bang>!?)\[(?P<text>[^\]]*)\]\((?P<target>[^)\s]+)\)")
_FENCE = re.compile(r"^\s*(```|~~~)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")

#: The pages written by on_files in this build (their links are already rewritten).
_GENERATED: set[str] = set()
#: The README's heading ids → the pages holding them, for the topic pages' links to README.md.
_ANCHORS: dict[str, str] = {}


@dataclass(frozen=True)
class Section:
    """A part of the README: its page's file name, title, and markdown (heading included)."""

    uri: str
    title: str
    text: str


def _outside_fences(lines: list[str]) -> list[bool]:
    """For each line, whether it is outside fenced code (fence lines count as inside)."""
    outside, inside = [], False
    for line in lines:
        if _FENCE.match(line):
            inside = not inside
            outside.append(False)
        else:
            outside.append(not inside)
    return outside


def _heading_id(text: str) -> str:
    """The id the toc extension gives a heading (markup dropped, as in its rendered text)."""
    plain = re.sub(r"[`*_]", "", _LINK.sub(lambda m: m.group("text"), text))
    return slugify(plain, "-")


def split_readme(text: str) -> list[Section]:
    """README.md as pages: the introduction (``index.md``) and one page per ``## `` section.

    Each section's ``## `` heading becomes its page's title (``# ``) and the deeper headings
    move up one level with it, so every page has one top-level heading.
    """
    lines = text.splitlines()
    outside = _outside_fences(lines)
    starts = [i for i, line in enumerate(lines) if outside[i] and line.startswith("## ")]
    bounds = [0, *starts, len(lines)]
    sections = []
    for start, end in zip(bounds[:-1], bounds[1:]):
        chunk = lines[start:end]
        if start == 0:
            title = chunk[0].removeprefix("# ").strip()
            sections.append(Section("index.md", title, "\n".join(chunk) + "\n"))
            continue
        title = chunk[0].removeprefix("## ").strip()
        body = [
            line[1:] if outside[start + k] and _HEADING.match(line) and line.startswith("##") else line
            for k, line in enumerate(chunk)
        ]
        sections.append(Section(_heading_id(title) + ".md", title, "\n".join(body) + "\n"))
    return sections


def _anchor_pages(sections: list[Section]) -> dict[str, str]:
    """Which page holds each heading id of the README."""
    pages: dict[str, str] = {}
    for section in sections:
        lines = section.text.splitlines()
        for line, outside in zip(lines, _outside_fences(lines)):
            if outside and (match := _HEADING.match(line)):
                pages.setdefault(_heading_id(match.group(2)), section.uri)
    return pages


def _code_span(text: str, path: str) -> str:
    """A link to a repository file as text: the path in a code span (after the text if it differs)."""
    named = text.strip("`")
    if named in (path, path.rstrip("/")):
        return f"`{named}`"
    return f"{text} (`{path}`)"


def _page_title(path: Path) -> str | None:
    """The text of a markdown file's first ``# `` heading outside fenced code."""
    lines = path.read_text(encoding="utf-8").splitlines()
    for line, outside in zip(lines, _outside_fences(lines)):
        if outside and line.startswith("# "):
            return line[2:].strip()
    return None


def rewrite_links(markdown: str, source: Path, page_uri: str, anchors: dict[str, str]) -> str:
    """Rewrite the links of ``markdown``, written in file ``source``, for the page ``page_uri``.

    ``anchors`` maps the README's heading ids to their pages (for ``#anchor`` and
    ``README.md#anchor`` links).
    """
    page_dir = (DOCS / page_uri).parent

    def to_page(uri: str, fragment: str) -> str:
        relative = os.path.relpath(DOCS / uri, page_dir).replace(os.sep, "/")
        return relative + (f"#{fragment}" if fragment else "")

    def rewrite(match: re.Match) -> str:
        bang, text, target = match.group("bang"), match.group("text"), match.group("target")
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto: ...
            return match.group(0)
        path, _, fragment = target.partition("#")
        if not path and source != README:  # an anchor on the same topic page
            return match.group(0)
        if not path or (source.parent / path).resolve() == README:
            uri = anchors.get(fragment) if fragment else "index.md"
            if uri is None:  # an unknown heading: left for mkdocs to report
                return match.group(0)
            same_page = uri == page_uri and fragment
            return f"{bang}[{text}]({'#' + fragment if same_page else to_page(uri, fragment)})"
        resolved = (source.parent / path).resolve()
        if resolved.is_relative_to(DOCS) and resolved.exists():
            if text.strip("`") == path and resolved.suffix == ".md":  # a bare file name: the page's title
                text = _page_title(resolved) or text
            return f"{bang}[{text}]({to_page(resolved.relative_to(DOCS).as_posix(), fragment)})"
        if resolved.is_relative_to(ROOT) and resolved.exists():
            repository_path = resolved.relative_to(ROOT).as_posix() + ("/" if resolved.is_dir() else "")
            return _code_span(text, repository_path)
        return match.group(0)  # a broken link: mkdocs --strict reports it

    lines = markdown.splitlines(keepends=True)
    return "".join(
        _LINK.sub(rewrite, line) if outside else line for line, outside in zip(lines, _outside_fences(lines))
    )


def _exports(package: str) -> list[str]:
    """``package.__all__``, read statically (``+=`` extensions included) as mkdocstrings reads it."""
    import griffe

    top, _, rest = package.partition(".")
    module = griffe.load(top, search_paths=[str(ROOT)], resolve_aliases=False)
    for part in rest.split(".") if rest else ():
        module = module[part]
    if module.exports is None:
        raise PluginError(f"{package} has no __all__ to document")
    return [str(name) for name in module.exports]


def api_markdown(page: ApiPage) -> str:
    """An API page: the package's docstring, then one entry per name of its ``__all__``, sorted."""
    names = sorted(_exports(page.package), key=lambda name: (name.lower(), name))
    blocks = [f"# `{page.title}`\n", page.intro + "\n"]
    blocks.append(f"::: {page.package}\n    options:\n      show_root_heading: false\n      members: false\n")
    blocks += [f"::: {page.package}.{name}\n    options:\n      heading_level: 2\n" for name in names]
    return "\n".join(blocks)


def _topic_pages() -> list[str]:
    """The hand-written pages in docs/ (sorted by file name)."""
    return sorted(path.name for path in DOCS.glob("*.md"))


def on_config(config, **kwargs):
    """The navigation: the README's sections in order, the topic pages, the API reference."""
    sections = split_readme(README.read_text(encoding="utf-8"))
    config["nav"] = [
        {"Home": "index.md"},
        {"Guide": [{section.title: section.uri} for section in sections[1:]]},
        {"Topics": _topic_pages()},
        {"API reference": [{page.title: page.uri} for page in API_PAGES]},
    ]
    return config


def on_files(files: Files, config, **kwargs) -> Files:
    """Add the README's pages and the API pages as generated files."""
    sections = split_readme(README.read_text(encoding="utf-8"))
    anchors = _anchor_pages(sections)
    generated = {section.uri: rewrite_links(section.text, README, section.uri, anchors) for section in sections}
    generated |= {page.uri: api_markdown(page) for page in API_PAGES}
    for uri, content in generated.items():
        if files.get_file_from_path(uri) is not None:
            raise PluginError(f"docs/{uri} clashes with a page generated from README.md or __all__: rename one")
        files.append(File.generated(config, uri, content=content))
    _GENERATED.clear()
    _GENERATED.update(generated)
    _ANCHORS.clear()
    _ANCHORS.update(anchors)
    return files


def on_page_markdown(markdown: str, page, config, files, **kwargs) -> str:
    """Rewrite the topic pages' links to repository files outside docs/ (and to README.md)."""
    if page.file.src_uri in _GENERATED:
        return markdown
    return rewrite_links(markdown, DOCS / page.file.src_uri, page.file.src_uri, _ANCHORS)


#: A Sphinx role before a code span, as the docstrings write cross-references
#: (``:class:`Atmosphere```): rendered as markdown it leaves the role's name as text.
_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|data|mod|exc|obj|const):(?=<code)")


def on_page_content(html: str, page, config, files, **kwargs) -> str:
    """Drop the role names the docstrings' Sphinx cross-references leave before code spans."""
    return _ROLE.sub("", html)
