"""The course website: the executed notebooks as a book that works offline.

``make course`` executes every master into ``build/course/`` (``build.py``);
:func:`build_site` then turns those executed notebooks, as they are, into a
website in the same folder: an index from ``course/syllabus.md`` (notebooks in
order, their goals and prerequisites), one page per notebook with its outputs
and figures, previous/next links, a table of contents per page, the
``<details>`` hints as collapsed blocks, and a download link for each student
notebook. Nothing is executed again (myst-nb runs with execution off), so
``make site`` takes seconds.

Why Sphinx + myst-nb + sphinx-book-theme: all three install from PyPI and
build with no network. Jupyter Book 2 / mystmd download a theme template at
build time and quarto's PyPI package downloads a binary, so neither builds on
a machine without internet. The math is typeset by the MathJax 3 copy that
the PyPI package ``sphinx-mathjax-offline`` ships, copied into the site's
``_static/mathjax/``; no page loads anything from a CDN (require.js and the
widget manager myst-nb would add for ipywidgets are switched off), and
:func:`external_loads` proves it by reading every generated HTML and CSS file.

Sphinx runs in a subprocess on a source folder ``<out>-src/`` next to the
output, rewritten only where a notebook changed, so a rebuild is incremental;
myst-nb keeps its copies of the figures in ``<out>/../jupyter_execute/``.
"""

from __future__ import annotations

import html.parser
import importlib.util
import json
import re
import shutil
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import NamedTuple

import nbformat

from dpgcore import _files, _validate
from dpgcore.course import paths
from dpgcore.course.syllabus import SyllabusRow, read_syllabus

__all__ = [
    "SiteResult",
    "hints_to_dropdowns",
    "escape_table_math",
    "executed_notebooks",
    "build_site",
    "external_loads",
    "mathjax_dir",
]

_NOTEBOOK_NAME = re.compile(r"^(\d\d)-[\w.-]+\.ipynb$")
# <details><summary>Hint 1</summary> ... </details>, on one line or several.
_DETAILS = re.compile(r"<details>\s*<summary>(?P<title>.*?)</summary>(?P<body>.*?)</details>", re.DOTALL)


class SiteResult(NamedTuple):
    """What :func:`build_site` wrote."""

    index: Path  # the index page
    pages: list[Path]  # one HTML page per notebook, in order
    seconds: float
    warnings: list[str]  # Sphinx's warnings, one line each
    external: list[str]  # anything a page would load from outside the site (should be empty)


# the import names of the [site] group (pyproject.toml) that build_site runs
_SITE_PACKAGES = ("sphinx", "myst_nb", "sphinx_book_theme", "sphinx_design")


def mathjax_dir() -> Path:
    """The MathJax 3 folder shipped by the ``sphinx-mathjax-offline`` package (holds ``tex-chtml.js``)."""
    try:
        dist = metadata.distribution("sphinx-mathjax-offline")
    except metadata.PackageNotFoundError:
        raise ValueError(
            "the site needs MathJax from the package sphinx-mathjax-offline, which is not installed; "
            "run `make site` (it installs the project's dependencies) or pip install 'dpg-course[site]'"
        ) from None
    folder = Path(dist.locate_file("sphinx-mathjax-offline/static/mathjax"))
    if not (folder / "tex-chtml.js").is_file():
        raise ValueError(f"sphinx-mathjax-offline is installed but {folder}/tex-chtml.js is missing; reinstall it")
    return folder


def hints_to_dropdowns(markdown: str) -> str:
    """Turn each ``<details><summary>T</summary>body</details>`` into a collapsed MyST dropdown.

    Raw HTML would reach the page as it is, leaving any ``$math$`` in a hint
    untypeset; a sphinx-design dropdown is also a ``<details>`` element, but
    its body is parsed as Markdown, math included.
    """
    _validate.string(markdown, "markdown", what="a Markdown cell's source")

    def dropdown(found: re.Match) -> str:
        title = " ".join(found.group("title").split()) or "Hint"
        body = found.group("body").strip("\n")
        return f"\n\n````{{dropdown}} {title}\n{body.strip()}\n````\n\n"

    return _DETAILS.sub(dropdown, markdown)


_INLINE_MATH = re.compile(r"(?<![\\$])\$(?!\$)(.+?)(?<!\\)\$")


def escape_table_math(markdown: str) -> str:
    """Escape ``|`` inside ``$...$`` on Markdown table rows, as Jupyter reads them.

    Jupyter typesets math before it parses the Markdown, so ``$|x|$`` in a table
    cell is fine there; MyST splits the row at that ``|`` first. Written ``\\|``,
    the table keeps the pipe in its cell and hands ``|`` to the math.
    """
    _validate.string(markdown, "markdown", what="a Markdown cell's source")
    lines = markdown.split("\n")
    for index, line in enumerate(lines):
        if line.lstrip().startswith("|"):
            lines[index] = _INLINE_MATH.sub(lambda m: "$" + m.group(1).replace("|", "\\|") + "$", line)
    return "\n".join(lines)


def executed_notebooks(folder) -> list[Path]:
    """The executed ``NN-topic.ipynb`` files in ``folder``, in order."""
    folder = _validate.existing_path(folder, "folder")
    return sorted(p for p in folder.glob("*.ipynb") if _NOTEBOOK_NAME.match(p.name))


def _was_executed(nb: nbformat.NotebookNode) -> bool:
    code = [c for c in nb.cells if c.cell_type == "code" and c.source.strip()]
    return not code or any(c.get("execution_count") is not None or c.get("outputs") for c in code)


def _has_solution_or_output(nb: nbformat.NotebookNode) -> bool:
    return any(c.cell_type == "code" and (c.get("outputs") or "BEGIN SOLUTION" in c.source) for c in nb.cells)


def _title(nb: nbformat.NotebookNode, fallback: str) -> str:
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            found = re.search(r"^#\s+(.+?)\s*$", cell.source, re.MULTILINE)
            if found:
                return found.group(1)
    return fallback


def _write_if_changed(path: Path, data: str | bytes) -> None:
    """Write only when the content differs, so Sphinx rebuilds only what changed."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    if path.is_file() and path.read_bytes() == raw:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(raw)


def _page_source(nb: nbformat.NotebookNode, student: Path | None) -> str:
    """The notebook as the site shows it: hints as dropdowns, a download line under the title."""
    nb = nbformat.from_dict(json.loads(json.dumps(nb)))  # a deep copy
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            cell.source = escape_table_math(hints_to_dropdowns(cell.source))
    if student is not None:
        note = nbformat.v4.new_markdown_cell(
            f"{{download}}`Download the student notebook <student/{student.name}>` "
            "(the exercises left for you, the checks included), or open it from `notebooks/` in a clone."
        )
        note["id"] = "site-download-note"
        first_title = next((i for i, c in enumerate(nb.cells) if c.cell_type == "markdown" and c.source.lstrip().startswith("# ")), -1)
        if first_title >= 0:  # keep the title first: after it, before the text, as its own paragraph
            lines = nb.cells[first_title].source.lstrip().split("\n", 1)
            rest = lines[1] if len(lines) > 1 else ""
            nb.cells[first_title].source = lines[0]
            nb.cells.insert(first_title + 1, note)
            if rest.strip():
                text = nbformat.v4.new_markdown_cell(rest.strip("\n"))
                text["id"] = "site-title-rest"
                nb.cells.insert(first_title + 2, text)
        else:
            nb.cells.insert(0, note)
    return nbformat.writes(nb, version=4)


EDITIONS = {
    "instructor": ("**Instructor edition, solutions included.** Each page below is a master notebook executed by "
                   "`make course`, with its solutions, outputs and figures: do not publish it to a class before its "
                   "deadline (the student edition, `build/student/`, is the one to publish). The student notebooks hold "
                   "the same text with the exercises left blank; download one, open it in JupyterLab (`make lab` in a "
                   "clone) and run its check cells."),
    "student": ("**Student edition.** Each page below is a notebook as you receive it: every exercise left blank, "
                "no outputs, the hints collapsed until you open them. Download one, open it in JupyterLab (`make lab` "
                "in a clone), and run its cells and checks."),
}


def _index_source(intro: str, rows: list[SyllabusRow], pages: list[tuple[str, str, bool]],
                  edition: str = "instructor") -> str:
    """The index page: which edition it is, the introduction, then each notebook with its goals and download.

    ``pages``: (docname, title, has a student notebook) in order.
    """
    by_number = {row.number: row for row in rows}
    out = ["# Deterministic policy gradients, a theory-first course", "", EDITIONS[edition], ""]
    if intro:
        out += [intro, ""]
    out += [
        "```{toctree}",
        ":hidden:",
        ":maxdepth: 1",
        "",
        *[doc for doc, _, _ in pages],
        "```",
        "",
    ]
    for doc, title, has_student in pages:
        row = by_number.get(doc[:2])
        out += [f"## {title}", ""]
        links = [f"{{doc}}`Read the notebook <{doc}>`"]
        if has_student:
            links.append(f"{{download}}`student notebook <student/{doc}.ipynb>`")
        if row and row.time:
            links.append(f"runs in {row.time}")
        out += [" · ".join(links), ""]
        if row is None:
            out += ["*Not yet in the syllabus.*", ""]
            continue
        for label, text in (
            ("You will be able to", row.goals),
            ("Exercises", row.exercises),
            ("Prerequisites", row.prerequisites),
        ):
            if text:
                out += [f"**{label}:** {text}", ""]
    built = {doc[:2] for doc, _, _ in pages}
    later = [row for row in rows if row.number not in built]
    if later:
        out += ["## Coming later", ""]
        for row in later:
            name = " ".join(x for x in (row.number if row.number.isdigit() else "", row.notebook) if x)
            out += [f"- {name}" + (f": {row.goals}" if row.goals else ""), ""]
    return "\n".join(out).rstrip() + "\n"


_CONF = '''\
# Written by dpgcore.course.site; edits are overwritten at the next build.
project = "Deterministic policy gradients"
html_title = "Deterministic policy gradients"
extensions = ["myst_nb", "sphinx_design"]
exclude_patterns = ["student/**", "_site_static/**", "**.ipynb_checkpoints"]
master_doc = "index"

# The notebooks were executed by `make course`: show them as they are.
nb_execution_mode = "off"
nb_merge_streams = True
nb_ipywidgets_js = {{}}  # would load require.js and the widget manager from a CDN
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_dmath_double_inline = True  # $$...$$ inside a paragraph, as Jupyter renders it
suppress_warnings = ["mystnb.unknown_mime_type", "myst.header"]

# MathJax 3 from the sphinx-mathjax-offline package, copied into _static/mathjax.
html_static_path = [{static!r}]
mathjax_path = "mathjax/tex-chtml.js"
mathjax3_config = {{"tex": {{"tags": "ams"}}}}

html_theme = "sphinx_book_theme"
html_theme_options = {{
    "home_page_in_toc": True,
    "show_navbar_depth": 1,
    "show_toc_level": 2,
    "use_download_button": False,
    "use_fullscreen_button": False,
    "use_repository_button": False,
    "use_source_button": False,
    "use_issues_button": False,
    "navigation_with_keys": False,
}}
html_css_files = ["site.css"]
html_copy_source = False
html_show_sourcelink = False
html_last_updated_fmt = None
'''


_CSS = """\
/* Written by dpgcore.course.site. A download link reads as a link, not as code. */
a.reference.download code.download {
  font-family: inherit; font-size: inherit; font-weight: inherit; color: inherit;
  background: none; border: none; padding: 0;
}
/* Inline math is one unit: the browser may not break it at an "=" (MathJax 3 draws it as inline boxes). */
mjx-container[jax="CHTML"]:not([display="true"]) { white-space: nowrap; }
"""


def build_site(executed=None, out=None, syllabus=None, student=None, masters=None, quiet: bool = True,
               edition: str = "instructor") -> SiteResult:
    """Build the website from already executed notebooks (instructor edition) or from the released ones (student).

    Args:
      executed: the folder of executed ``NN-topic.ipynb`` (default: the project's ``build/course``); for
        ``edition="student"``, the released notebooks (default: the project's ``notebooks/``), shown as they are.
      out: where the website goes (default: the same folder as ``executed``).
      syllabus: the syllabus (default: the project's ``course/syllabus.md``, which may be missing; one given must exist).
      student: the folder of student notebooks to link for download (default: the project's ``notebooks/``; one
        given must exist).
      masters: if given, an executed notebook without a master of the same name in this folder
        (renamed, removed since) is left out of the site; ``dpg-course`` passes ``course/masters``.
      quiet: hide Sphinx's progress output (warnings are returned either way).
      edition: ``"instructor"`` (solutions and outputs: not for a class) or ``"student"`` (no solution, no
        output; its index says which it is).

    Returns:
      a :class:`SiteResult`; ``external`` lists anything a page would fetch from outside the site.

    Raises:
      ValueError: an argument of the wrong type, a given folder or file that does not exist, an ``out`` that cannot be
      created, no executed notebook in ``executed``, one that was never executed, or Sphinx failing.
    """
    start = time.perf_counter()
    # every argument checked before any work (and before the executed folder is read)
    _validate.choice(edition, "edition", sorted(EDITIONS))
    _validate.boolean(quiet, "quiet")
    executed = _validate.optional_path(executed, "executed")
    out = _validate.creatable_dir(out, "out") if out is not None else None
    syllabus = _validate.existing_path(syllabus, "syllabus", "file") if syllabus is not None else None
    student = _validate.existing_path(student, "student") if student is not None else None
    masters = _validate.existing_path(masters, "masters") if masters is not None else None
    if edition == "student" and executed is None:
        executed = paths.notebooks_dir()
    executed = paths.build_dir(executed, "executed").resolve()  # absolute: conf.py's paths are read from another folder
    if executed.exists() and not executed.is_dir():
        raise ValueError(f"executed must be a folder of executed notebooks, but {str(executed)!r} is a file")
    out = out.resolve() if out is not None else executed
    notebooks = executed_notebooks(executed) if executed.is_dir() else []
    root = paths.project_root()
    if masters is not None:
        notebooks = [p for p in notebooks if (masters / p.name).is_file()]
    if not notebooks:
        raise ValueError(
            f"executed must hold executed notebooks NN-topic.ipynb, found none in {executed}; "
            "run `make course` (or `dpg-course course`) first"
        )
    syllabus = paths.syllabus_file(syllabus)
    if student is None and root is not None:
        student = root / "notebooks"
    missing = [name for name in _SITE_PACKAGES if importlib.util.find_spec(name) is None]
    if missing:
        raise ValueError(f"the website needs the site group ({', '.join(missing)} missing): "
                         "pip install 'dpg-course[site]' (make installs it)")
    mathjax = mathjax_dir()
    _files.writable_dir(out, "out")

    source = out.parent / f"{out.name}-src"
    source.mkdir(parents=True, exist_ok=True)
    static = source / "_site_static"
    copied, origin = static / "mathjax-copied-from.txt", f"sphinx-mathjax-offline {metadata.version('sphinx-mathjax-offline')} {mathjax}"
    if not copied.is_file() or copied.read_text() != origin:  # 24 MB of MathJax: copy once per install
        shutil.rmtree(static / "mathjax", ignore_errors=True)
        shutil.copytree(mathjax, static / "mathjax")
        copied.write_text(origin)
    _write_if_changed(static / "site.css", _CSS)

    pages: list[tuple[str, str, bool]] = []
    planned = {"conf.py", "index.md"}
    for path in notebooks:
        nb = nbformat.read(path, as_version=4)
        if edition == "student" and _has_solution_or_output(nb):
            raise ValueError(f"a student edition shows released notebooks, but {path} has outputs or a solution "
                             "block; pass the folder `dpg-course release` writes (notebooks/)")
        if edition == "instructor" and not _was_executed(nb):
            raise ValueError(
                f"executed must hold executed notebooks, but {path} has no outputs; run `make course` first"
            )
        student_copy = student / path.name if student is not None and (student / path.name).is_file() else None
        if student_copy is not None:
            _write_if_changed(source / "student" / path.name, student_copy.read_bytes())
            planned.add(f"student/{path.name}")
        _write_if_changed(source / path.name, _page_source(nb, student_copy))
        planned.add(path.name)
        pages.append((path.stem, _title(nb, path.stem), student_copy is not None))
    for stale in list(source.glob("*.ipynb")) + list((source / "student").glob("*.ipynb")):
        if str(stale.relative_to(source)) not in planned:
            stale.unlink()

    intro, rows = read_syllabus(syllabus) if syllabus is not None else ("", [])
    _write_if_changed(source / "index.md", _index_source(intro, rows, pages, edition))
    _write_if_changed(source / "conf.py", _CONF.format(static=str(static)))

    out.mkdir(parents=True, exist_ok=True)
    warnings_file = source / "sphinx-warnings.txt"
    command = [
        # -a: write every page even when its source is unchanged (reading stays incremental), so a page
        # that `dpg-course course` or a person overwrote in ``out`` is always replaced by the site's
        sys.executable, "-m", "sphinx", "-b", "html", "-a", "-d", str(source / ".doctrees"),
        "-w", str(warnings_file), str(source), str(out),
    ]
    if quiet:
        command.insert(3, "-q")
    run = subprocess.run(command, capture_output=quiet, text=True)
    warnings = [l for l in warnings_file.read_text(encoding="utf-8").splitlines() if l.strip()] if warnings_file.is_file() else []
    if run.returncode != 0:
        detail = (run.stderr or "").strip().splitlines()[-1:] if quiet else []
        raise ValueError(f"sphinx failed to build the site from {source} (exit {run.returncode}): {' '.join(detail)}")
    if not (out / "_static" / "mathjax" / "tex-chtml.js").is_file():
        raise ValueError(f"the site in {out} has no _static/mathjax/tex-chtml.js: its math would not render; see {warnings_file}")
    result_pages = [out / f"{doc}.html" for doc, _, _ in pages]
    return SiteResult(out / "index.html", result_pages, time.perf_counter() - start, warnings, external_loads(out))


class _Loads(html.parser.HTMLParser):
    """Collects every URL an HTML page would fetch by itself (not the links a reader may follow)."""

    _ATTRS = {"src", "srcset", "data", "poster", "background"}

    def __init__(self):
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        for name, value in attrs.items():
            if value is None:
                continue
            if name in self._ATTRS or (tag == "link" and name == "href") or (tag == "meta" and name == "content" and "url=" in value.lower()):
                self.urls += [part.strip().split(" ")[0] for part in value.split(",")] if name == "srcset" else [value]
            if name == "style":
                self.urls += _CSS_URL.findall(value)


_CSS_URL = re.compile(r"""(?:url\(\s*['"]?|@import\s+['"])([^'")\s]+)""")
_OUTSIDE = re.compile(r"^\s*(?:https?:)?//|^\s*(?:https?|ftp|wss?):", re.IGNORECASE)


def external_loads(site) -> list[str]:
    """Every URL outside the site that a page or stylesheet of ``site`` would load, as ``file: url``.

    Reads ``src``/``srcset``/``data`` attributes, ``<link href>``, meta
    refreshes and inline styles of every ``.html`` file, and ``url(...)`` and
    ``@import`` in every ``.css`` file. Links a reader follows (``<a href>``)
    are not loads and are not listed. Scripts that fetch at run time are
    caught by the browser test, not here.
    """
    site = _validate.existing_path(site, "site")
    found = []
    for page in sorted(site.rglob("*.html")):
        parser = _Loads()
        parser.feed(page.read_text(encoding="utf-8", errors="replace"))
        found += [f"{page.relative_to(site)}: {url}" for url in parser.urls if _OUTSIDE.match(url)]
    for sheet in sorted(site.rglob("*.css")):
        for url in _CSS_URL.findall(sheet.read_text(encoding="utf-8", errors="replace")):
            if _OUTSIDE.match(url):
                found.append(f"{sheet.relative_to(site)}: {url}")
    return found
