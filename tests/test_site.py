"""The course website, in a real browser: offline, math typeset, figures loaded, links resolve.

The site is built from two cheap masters (00, 01) executed into a temporary
folder, plus a small synthetic notebook that carries what the masters may not
have yet (a hint with math, a figure); the real `make course` builds the same
way from every master. Chromium is Debian's `/usr/bin/chromium` (`.ci/run`
installs it with apt-get), driven by Playwright's Python package; Playwright's
own browser download is never used.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import functools
import html.parser
import http.server
import json
import os
import shutil
import struct
import threading
import zlib
from pathlib import Path
from urllib.parse import urldefrag, urlparse
from urllib.request import urlopen

import nbformat
import pytest

from dpgcore.course import build, release, site, syllabus

ROOT = Path(__file__).resolve().parents[1]
MASTERS = ROOT / "course" / "masters"
NOTEBOOKS = ROOT / "notebooks"
CHEAP = ["00-autodiff-and-gradient-checks.ipynb", "01-dpg-theorem.ipynb"]
# One worker runs this file's tests (make test's --dist loadgroup): its fixtures build the site once, and the
# other worker does other work meanwhile instead of waiting on the build's lock (32 s of the CI log's durations).
pytestmark = pytest.mark.xdist_group("site")
MATH_PAGE = "01-dpg-theorem.html"
SCREENSHOTS = ROOT / "build" / "site-test"
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


def _png(width: int, height: int) -> bytes:
    """A tiny solid PNG, written by hand so the fixture needs no plotting library."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    rows = b"".join(b"\x00" + b"\x30\x60\xc0" * width for _ in range(height))
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


def _fixture_notebook() -> nbformat.NotebookNode:
    """An 'executed' notebook with a hint holding math, and a figure output."""
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [
        nbformat.v4.new_markdown_cell("# 98 · Site fixture\n\nInline $x^2$ and display math:\n\n$$\\int_0^1 x\\,dx = \\tfrac12.$$"),
        nbformat.v4.new_markdown_cell("| case | value |\n| --- | --- |\n| on an arc | $\\frac{r}{|x|}$, $\\|v\\|$ |"),
        nbformat.v4.new_markdown_cell(
            "## Exercise 98.1\n\nWrite it.\n\n"
            "<details><summary>Hint 1</summary>Start from $\\nabla_a Q(s, a)$.</details>\n"
            "<details><summary>Hint 2</summary>\n\nThe key step: $\\gamma P V$.\n</details>"
        ),
        nbformat.v4.new_code_cell(
            "import pathlib; pathlib.Path('executed-again.txt').write_text('x'); print('fresh output')", execution_count=1,
            outputs=[nbformat.v4.new_output("stream", name="stdout", text="stored output\n")],
        ),
        nbformat.v4.new_code_cell(
            "print('a figure')", execution_count=2,
            outputs=[
                nbformat.v4.new_output("stream", name="stdout", text="a figure, with $ in code output\n"),
                nbformat.v4.new_output("display_data", data={"image/png": base64.b64encode(_png(40, 20)).decode(), "text/plain": "<Figure>"}),
            ],
        ),
    ]
    return nb


@pytest.fixture(scope="module")
def built_site(tmp_path_factory):
    """Executes masters 00 and 01 once (about 10-15 s each on an idle 2-core machine) and builds the site.

    DPGCORE_SITE_TEST_EXECUTED=FOLDER reuses 00 and 01 already executed there (e.g. build/course) instead;
    DPGCORE_SITE_TEST_SITE=build/course runs the tests on the whole site `make course` built (the
    fixture notebook's own tests then skip).
    """
    whole = os.environ.get("DPGCORE_SITE_TEST_SITE")
    if whole:
        folder = Path(whole).resolve()
        pages = [folder / p.with_suffix(".html").name for p in site.executed_notebooks(folder)]
        log = folder.parent / f"{folder.name}-src" / "sphinx-warnings.txt"
        warnings = [l for l in log.read_text().splitlines() if l.strip()] if log.is_file() else []
        return site.SiteResult(folder / "index.html", pages, 0.0, warnings, site.external_loads(folder))
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return _build_test_site(tmp_path_factory.mktemp("site"))
    # Under pytest-xdist both workers run tests of this file: the first one to get here builds, the other waits.
    shared = tmp_path_factory.getbasetemp().parent  # this session's folder, common to its workers
    with open(shared / "site.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        record = shared / "site.json"
        if not record.is_file():
            work = shared / "site"
            work.mkdir()
            record.write_text(json.dumps(_build_test_site(work)._asdict(), default=str))
        saved = json.loads(record.read_text())
    return site.SiteResult(Path(saved["index"]), [Path(p) for p in saved["pages"]], saved["seconds"], saved["warnings"], saved["external"])


def _build_test_site(work: Path) -> site.SiteResult:
    executed = work / "course"
    executed.mkdir()
    reuse = os.environ.get("DPGCORE_SITE_TEST_EXECUTED")
    for name in CHEAP:
        if reuse:
            shutil.copy(Path(reuse) / name, executed / name)
            continue
        result = build.execute_notebook(MASTERS / name, executed)
        assert result.ok, f"{name} failed to execute: {result.error}"
    nbformat.write(_fixture_notebook(), executed / "98-site-fixture.ipynb")
    student = work / "student"
    student.mkdir()
    for name in CHEAP:
        shutil.copy(ROOT / "notebooks" / name, student / name)
    return site.build_site(executed, executed, syllabus=ROOT / "course" / "syllabus.md", student=student)


# ---------------------------------------------------------------- without a browser


FIXTURE_PAGE = "98-site-fixture.html"


def _need_fixture(built_site):
    if not (built_site.index.parent / FIXTURE_PAGE).is_file():
        pytest.skip("the fixture notebook is only in the test's own site (DPGCORE_SITE_TEST_SITE is set)")


def test_site_has_an_index_and_one_page_per_executed_notebook(built_site):
    assert built_site.index.is_file()
    names = [p.name for p in built_site.pages]
    if os.environ.get("DPGCORE_SITE_TEST_SITE") is None:
        assert names == ["00-autodiff-and-gradient-checks.html", "01-dpg-theorem.html", FIXTURE_PAGE]
    assert names and all(p.is_file() for p in built_site.pages)


def test_site_builds_without_sphinx_warnings(built_site):
    # a warning is a broken cross-reference, an unknown directive or an unreadable output: all show on the page
    assert built_site.warnings == [], "\n".join(built_site.warnings)


def test_site_html_and_css_load_nothing_from_outside(built_site):
    assert built_site.external == [], built_site.external
    assert (built_site.index.parent / "_static" / "mathjax" / "tex-chtml.js").is_file()


def test_site_offers_each_student_notebook_for_download(built_site):
    folder = built_site.index.parent
    downloads = sorted(p.name for p in (folder / "_downloads").rglob("*.ipynb"))
    expected = sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb") if (folder / p.with_suffix(".html").name).is_file())
    assert downloads == expected
    for name in expected:  # the copy offered is the student notebook, not the executed master
        offered = next((folder / "_downloads").rglob(name))
        assert offered.read_bytes() == (ROOT / "notebooks" / name).read_bytes()


def test_external_loads_finds_cdn_scripts_styles_and_css_urls(tmp_path):
    (tmp_path / "a.html").write_text(
        '<script src="https://cdn.example/require.js"></script><link rel="stylesheet" href="//fonts.example/f.css">'
        '<img src="_images/ok.png"><a href="https://arxiv.org/abs/1">a link is not a load</a>'
    )
    (tmp_path / "s.css").write_text("@font-face { src: url('https://fonts.example/x.woff2'); } .a { background: url(ok.png); }")
    found = site.external_loads(tmp_path)
    assert found == [
        "a.html: https://cdn.example/require.js",
        "a.html: //fonts.example/f.css",
        "s.css: https://fonts.example/x.woff2",
    ]


def test_hints_become_collapsed_dropdowns_with_their_markdown_kept():
    text = "Task.\n\n<details><summary>Hint 1</summary>where $x$ starts</details>\n<details>\n<summary>Hint 2</summary>\n\nkey step\n</details>"
    out = site.hints_to_dropdowns(text)
    assert "<details>" not in out
    assert "````{dropdown} Hint 1\nwhere $x$ starts\n````" in out
    assert "````{dropdown} Hint 2\nkey step\n````" in out
    assert out.startswith("Task.")


def test_pipes_in_table_math_are_escaped_only_on_table_rows():
    text = "| arc | $\\frac{r}{|x|}$ and $\\|v\\|$ | `a|b` |\nprose $|x|$"
    assert site.escape_table_math(text) == "| arc | $\\frac{r}{\\|x\\|}$ and $\\\\|v\\\\|$ | `a|b` |\nprose $|x|$"


def test_read_syllabus_finds_columns_by_name_and_keeps_pipes_in_code(tmp_path):
    path = tmp_path / "syllabus.md"
    path.write_text(
        "# Syllabus\n\nIntro line.\n\n| # | notebook | prerequisites | you will be able to |\n| --- | --- | --- | --- |\n"
        "| 01 | dpg-theorem | 00 | derive `P(s'|s, a)` things |\n| later | D4PG | | |\n\nAfter.\n"
    )
    intro, rows = syllabus.read_syllabus(path)
    assert intro == "Intro line."
    assert rows[0] == syllabus.SyllabusRow("01", "dpg-theorem", "derive `P(s'|s, a)` things", "", "00", "")
    assert rows[1].number == "later" and len(rows) == 2


def test_course_build_starts_the_longest_notebooks_first(tmp_path):
    path = tmp_path / "syllabus.md"
    path.write_text("| # | notebook | time |\n| --- | --- | --- |\n| 00 | short | 5 s |\n| 01 | long | 60 s |\n"
                    "| 02 | middle | 12.5 s |\n| 03 | untimed | a minute |\n")
    names = ["00-short.ipynb", "01-long.ipynb", "02-middle.ipynb", "03-untimed.ipynb", "04-new.ipynb"]
    order = build.longest_first([tmp_path / n for n in reversed(names)], syllabus=path)
    # no time in seconds (a new notebook, or prose): it may be long, so it starts first, in name order
    assert [p.name for p in order] == ["03-untimed.ipynb", "04-new.ipynb", "01-long.ipynb", "02-middle.ipynb", "00-short.ipynb"]


def test_build_site_works_from_relative_paths(tmp_path, monkeypatch):
    # `make site` passes build/course: every path Sphinx reads from conf.py must still resolve
    (tmp_path / "b" / "course").mkdir(parents=True)
    nbformat.write(_fixture_notebook(), tmp_path / "b" / "course" / "98-site-fixture.ipynb")
    (tmp_path / "b" / "student").mkdir()  # no student notebook in it: no download link
    (tmp_path / "b" / "syllabus.md").write_text("A course without a syllabus table.\n")
    monkeypatch.chdir(tmp_path)
    result = site.build_site("b/course", "b/course", syllabus="b/syllabus.md", student="b/student")
    assert result.warnings == [], result.warnings
    assert (tmp_path / "b" / "course" / "_static" / "mathjax" / "tex-chtml.js").is_file()
    assert [p.name for p in result.pages] == [FIXTURE_PAGE] and result.pages[0].is_file()
    # nothing runs twice: the page shows the stored output and no cell ran again
    text = result.pages[0].read_text()
    assert "stored output" in text and "fresh output\n" not in text.replace("print('fresh output')", "")
    assert not list(tmp_path.rglob("executed-again.txt"))


def test_build_site_refuses_a_folder_without_executed_notebooks(tmp_path):
    with pytest.raises(ValueError, match="executed must hold executed notebooks.*make course"):
        site.build_site(tmp_path, tmp_path / "out")
    # a folder or file given explicitly must exist: a typo would otherwise build a site without it
    for kwargs, name in (({"syllabus": tmp_path / "missing.md"}, "syllabus"), ({"student": tmp_path / "nowhere"}, "student"),
                         ({"masters": tmp_path / "nowhere"}, "masters")):
        with pytest.raises(ValueError, match=f"{name} must be an existing (file|folder), but .* does not exist"):
            site.build_site(tmp_path, tmp_path / "out", **kwargs)
    assert not (tmp_path / "out").exists()
    shutil.copy(MASTERS / CHEAP[0], tmp_path / CHEAP[0])  # a master straight from git has no outputs
    with pytest.raises(ValueError, match="has no outputs; run `make course` first"):
        site.build_site(tmp_path, tmp_path / "out")


def test_build_site_without_the_site_group_names_it_before_any_work(tmp_path, monkeypatch):
    monkeypatch.setattr(site, "_SITE_PACKAGES", ("sphinx", "no_such_site_package"))
    with pytest.raises(ValueError, match=r"needs the site group \(no_such_site_package missing\): pip install 'dpg-course\[site\]'"):
        site.build_site(NOTEBOOKS, tmp_path / "out", edition="student")
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- in a browser


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@contextlib.contextmanager
def _serve(folder):
    """``folder`` on 127.0.0.1 (a free port) from a thread; yields the base URL."""
    handler = functools.partial(_QuietHandler, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()


@pytest.fixture(scope="module")
def served(built_site):
    with _serve(built_site.index.parent) as base:
        yield base


@pytest.fixture(scope="module")
def student_served(student_site):
    with _serve(student_site.index.parent) as base:
        yield base


@pytest.fixture(scope="module")
def chromium():
    """Playwright's chromium launcher, for Debian's binary; skips when there is no browser."""
    if not CHROMIUM.is_file():
        pytest.skip(f"no browser: {CHROMIUM} is missing (install Debian's chromium: apt-get install chromium; .ci/run does)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is missing: pip install -e '.[browser]'")
    with sync_api.sync_playwright() as playwright:
        yield playwright.chromium


def _launch(chromium, profile: Path):
    return chromium.launch_persistent_context(
        str(profile),  # a fresh user-data-dir
        executable_path=str(CHROMIUM),
        headless=True,
        args=CHROMIUM_ARGS,
        viewport={"width": 1280, "height": 900},
    )


@pytest.fixture(scope="module")
def browser_context(chromium, tmp_path_factory):
    context = _launch(chromium, tmp_path_factory.mktemp("chromium-profile"))
    try:
        yield context
    finally:
        context.close()


@pytest.fixture(scope="module")
def crawl(served, browser_context):
    return _crawl(served, browser_context)


@pytest.fixture(scope="module")
def student_crawl(student_served, browser_context):
    return _crawl(student_served, browser_context)


def _crawl(served, browser_context):
    """Visits every page reachable from the index; records every request and aborts those leaving the site."""
    outside: list[str] = []
    local = urlparse(served).netloc

    def route(r):
        if urlparse(r.request.url).netloc == local:
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    browser_context.route("**/*", route)
    pages: dict[str, dict] = {}
    queue = [served + "index.html"]
    page = browser_context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(f"{page.url}: {err}"))
    while queue:
        url = queue.pop(0)
        if url in pages:
            continue
        response = page.goto(url, wait_until="networkidle")
        info = {
            "status": response.status if response else None,
            "images": page.eval_on_selector_all("img", "els => els.map(e => [e.currentSrc || e.src, e.complete, e.naturalWidth])"),
            "links": page.eval_on_selector_all("a[href]", "els => els.map(e => e.href)"),
            "dropdowns": page.eval_on_selector_all("details.sd-dropdown", "els => els.map(e => e.open)"),
            "has_math": page.evaluate("() => document.querySelector('.math') !== null"),
        }
        pages[url] = info
        for link in info["links"]:
            target, _ = urldefrag(link)
            if target.startswith(served) and target.endswith(".html") and target not in pages:
                queue.append(target)
    page.close()
    browser_context.unroute("**/*")
    return {"pages": pages, "outside": outside, "errors": errors, "base": served}


def test_every_page_loads_and_requests_nothing_outside_the_site(crawl, built_site):
    pages = crawl["pages"]
    for name in ["index.html"] + [p.name for p in built_site.pages]:
        assert crawl["base"] + name in pages, f"{name} is not reachable from the index"
    bad = {url: info["status"] for url, info in pages.items() if info["status"] != 200}
    assert not bad, f"pages that did not load: {bad}"
    assert crawl["outside"] == [], f"requests that left 127.0.0.1: {sorted(set(crawl['outside']))}"
    assert crawl["errors"] == [], f"JavaScript errors: {crawl['errors']}"


def test_every_figure_has_loaded(crawl):
    counted = 0
    for url, info in crawl["pages"].items():
        for src, complete, width in info["images"]:
            assert complete and width > 0, f"{url}: image {src} did not load (naturalWidth {width})"
            counted += 1
    assert counted >= 2  # at least 01's figures


def test_every_internal_link_resolves(crawl):
    base, fetched, broken = crawl["base"], {}, []
    for url, info in crawl["pages"].items():
        for link in info["links"]:
            target, fragment = urldefrag(link)
            if not target.startswith(base):
                continue
            if target not in fetched:
                try:
                    with urlopen(target, timeout=10) as response:
                        fetched[target] = response.read().decode("utf-8", "replace") if target.endswith(".html") else ""
                except Exception as err:  # 404 and friends
                    fetched[target] = None
                    broken.append(f"{url} -> {link}: {err}")
                    continue
            body = fetched[target]
            if body and fragment and f'id="{fragment}"' not in body and f'name="{fragment}"' not in body:
                broken.append(f"{url} -> {link}: no element with id {fragment!r}")
    assert not broken, "broken internal links:\n" + "\n".join(broken[:20])


def test_hints_are_collapsed_until_opened(crawl, built_site):
    for url, info in crawl["pages"].items():
        assert not any(info["dropdowns"]), f"{url}: a hint is open before the reader asks for it"
    _need_fixture(built_site)
    fixture = crawl["pages"][crawl["base"] + FIXTURE_PAGE]
    assert len(fixture["dropdowns"]) == 2


_VISIBLE_TEXT_WITH_DOLLARS = """() => {
  const skip = new Set(['PRE', 'CODE', 'SCRIPT', 'STYLE', 'TEXTAREA', 'MJX-CONTAINER', 'MJX-ASSISTIVE-MML']);
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  const found = [];
  for (let node = walker.nextNode(); node; node = walker.nextNode()) {
    let el = node.parentElement, skipped = false;
    for (; el; el = el.parentElement) { if (skip.has(el.tagName) || el.classList.contains('highlight')) { skipped = true; break; } }
    if (!skipped && /\\$|\\\\\\(|\\\\\\[/.test(node.textContent)) found.push(node.textContent.trim().slice(0, 80));
  }
  return found;
}"""


def _typeset(page):
    """Wait until MathJax has typeset the page; fail naming the page when MathJax never starts."""
    try:
        page.wait_for_function("() => window.MathJax && MathJax.startup && MathJax.startup.promise", timeout=20_000)
    except Exception as err:  # playwright's TimeoutError
        pytest.fail(f"MathJax never started on {page.url} (not loaded from _static/mathjax?): {type(err).__name__}")
    page.evaluate("() => MathJax.startup.promise")


def _math_pages():
    whole = os.environ.get("DPGCORE_SITE_TEST_SITE")
    if whole:  # every notebook page of the whole site
        return [p.with_suffix(".html").name for p in site.executed_notebooks(whole)]
    return [MATH_PAGE, FIXTURE_PAGE]


@pytest.mark.parametrize("name", _math_pages())
def test_math_is_typeset_with_no_raw_delimiters_left(served, browser_context, name):
    page = browser_context.new_page()
    page.goto(served + name, wait_until="networkidle")
    _typeset(page)
    page.evaluate("() => document.querySelectorAll('details').forEach(d => d.open = true)")  # math in hints too
    spans = page.eval_on_selector_all(".math", "els => els.length")
    rendered = page.eval_on_selector_all("mjx-container", "els => els.length")
    errors = page.eval_on_selector_all("mjx-merror", "els => els.map(e => e.textContent)")
    raw = page.evaluate(_VISIBLE_TEXT_WITH_DOLLARS)
    # an inline formula drawn on two lines (broken at an "=") has two client rectangles
    broken = page.eval_on_selector_all('mjx-container:not([display="true"])',
                                       "els => els.filter(e => e.getClientRects().length > 1).map(e => e.textContent.slice(0, 40))")
    page.close()
    assert not broken, f"{name}: inline math broken across lines: {broken[:5]}"
    assert spans > 0 and rendered >= spans, f"{name}: {spans} math elements but {rendered} typeset by MathJax"
    assert not errors, f"{name}: MathJax could not typeset {errors[:5]}"
    assert not raw, f"{name}: raw math delimiters in the text: {raw[:5]}"


def test_notebook_page_has_navigation_toc_and_download(served, browser_context, built_site):
    page = browser_context.new_page()
    page.goto(served + MATH_PAGE, wait_until="networkidle")
    prev_link = page.eval_on_selector_all("a.left-prev", "els => els.map(e => e.getAttribute('href'))")
    next_link = page.eval_on_selector_all("a.right-next", "els => els.map(e => e.getAttribute('href'))")
    toc = page.eval_on_selector_all(".bd-toc-nav a, #bd-toc-nav a, .page-toc a", "els => els.map(e => e.textContent.trim())")
    download = page.eval_on_selector_all("a.download", "els => els.map(e => e.getAttribute('href'))")
    page.close()
    order = [p.name for p in built_site.pages]
    assert prev_link == ["00-autodiff-and-gradient-checks.html"]
    assert next_link == [order[order.index(MATH_PAGE) + 1]]
    assert len(toc) >= 3, f"the page's table of contents has {toc}"
    assert any(href.endswith("01-dpg-theorem.ipynb") for href in download), download


def test_hint_opens_when_its_summary_is_clicked(served, browser_context, built_site):
    _need_fixture(built_site)
    page = browser_context.new_page()
    page.goto(served + FIXTURE_PAGE, wait_until="networkidle")
    first = page.locator("details.sd-dropdown").first
    assert first.evaluate("d => d.open") is False
    first.locator("summary").click()
    opened = first.evaluate("d => d.open")
    page.close()
    assert opened is True


def test_screenshots_of_index_and_notebook_01_are_written(served, browser_context):
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page = browser_context.new_page()
    for name in ["index.html", MATH_PAGE]:
        page.goto(served + name, wait_until="networkidle")
        if name == MATH_PAGE:
            _typeset(page)
            page.locator("mjx-container").nth(3).scroll_into_view_if_needed()
        shot = SCREENSHOTS / name.replace(".html", ".png")
        page.screenshot(path=str(shot))
        assert shot.stat().st_size > 10_000, f"{shot} is too small to show the page"
    page.close()


def test_notebook_01_is_typeset_when_opened_from_disk_with_the_network_off(built_site, chromium, tmp_path_factory):
    # file:// with every other request aborted: a student who double-clicks the page on a train
    blocked: list[str] = []

    def route(r):
        if r.request.url.startswith("file:"):
            r.continue_()
        else:
            blocked.append(r.request.url)
            r.abort()

    context = _launch(chromium, tmp_path_factory.mktemp("chromium-offline"))
    try:
        context.route("**/*", route)
        page = context.new_page()
        page.goto((built_site.index.parent / MATH_PAGE).as_uri(), wait_until="load")
        _typeset(page)
        rendered = page.eval_on_selector_all("mjx-container", "els => els.length")
        spans = page.eval_on_selector_all(".math", "els => els.length")
        fonts = page.evaluate(
            "() => Promise.all(Array.from(document.fonts).filter(f => f.family.startsWith('MJX') && f.status !== 'unloaded')"
            ".map(f => f.loaded.then(() => f.family + ':' + f.status, () => f.family + ':error')))"
        )
    finally:
        context.close()
    assert blocked == [], f"from disk the page still asks for {blocked}"
    assert spans > 0 and rendered >= spans, f"{rendered} of {spans} math elements typeset from disk"
    assert fonts and not [f for f in fonts if f.endswith(":error")], f"MathJax fonts from disk: {fonts}"


# ---------------------------------------------------------------- the student edition


@pytest.fixture(scope="module")
def student_site(tmp_path_factory):
    """The student edition from every released notebook (nothing to execute: about 10 s of Sphinx)."""
    return site.build_site(ROOT / "notebooks", tmp_path_factory.mktemp("student-site") / "student", edition="student")


class _Text(html.parser.HTMLParser):
    """The text of a page as a reader (or a search engine) gets it: no script, no style, highlighting undone."""

    def __init__(self):
        super().__init__()
        self.parts, self._skip = [], 0

    def handle_starttag(self, tag, attrs):
        self._skip += tag in ("script", "style")

    def handle_endtag(self, tag):
        self._skip -= tag in ("script", "style") and self._skip > 0

    def handle_data(self, data):
        if not self._skip:
            self.parts.append(data)


def _page_text(path: Path) -> str:
    parser = _Text()
    parser.feed(path.read_text(encoding="utf-8"))
    return " ".join("".join(parser.parts).split())


def _secret_solution_lines() -> dict[str, list[str]]:
    """Per master, the lines of its solution blocks (16+ characters) that no released notebook has anywhere."""
    released = " ".join(" ".join(c.source.split()) for path in sorted((ROOT / "notebooks").glob("*.ipynb"))
                        for c in nbformat.read(path, as_version=4).cells)
    secrets = {}
    for master in sorted(MASTERS.glob("*.ipynb")):
        lines, inside = [], False
        for cell in nbformat.read(master, as_version=4).cells:
            for line in cell.source.splitlines() if cell.cell_type == "code" else []:
                if release.BEGIN in line:
                    inside = True
                elif "### END SOLUTION" in line:
                    inside = False
                elif inside and len(" ".join(line.split())) >= 16 and " ".join(line.split()) not in released:
                    lines.append(" ".join(line.split()))
        secrets[master.stem] = lines
    return secrets


def test_student_edition_shows_no_line_of_any_solution(student_site, built_site):
    secrets = _secret_solution_lines()
    assert sum(map(len, secrets.values())) > 100  # what is looked for
    assert [p.stem for p in student_site.pages] == [m.stem for m in sorted(MASTERS.glob("*.ipynb"))]
    for page in student_site.pages + [student_site.index]:
        text = _page_text(page)
        shown = [line for lines in secrets.values() for line in lines if line in text]
        assert not shown, f"{page.name} shows solution lines: {shown[:3]}"
    assert "Student edition." in _page_text(student_site.index)
    # the search can find them: the instructor edition (the executed masters) shows them
    if not os.environ.get("DPGCORE_SITE_TEST_SITE"):
        instructor = _page_text(built_site.index.parent / "00-autodiff-and-gradient-checks.html")
        assert sum(line in instructor for line in secrets["00-autodiff-and-gradient-checks"]) >= 3
        assert "Instructor edition, solutions included." in _page_text(built_site.index)


def test_student_edition_refuses_executed_notebooks(built_site, tmp_path):
    with pytest.raises(ValueError, match="a student edition shows released notebooks"):
        site.build_site(built_site.index.parent, tmp_path / "student", edition="student")


def test_student_edition_pages_load_offline_with_hints_collapsed(student_crawl, student_site):
    pages = student_crawl["pages"]
    for name in ["index.html"] + [p.name for p in student_site.pages]:
        assert student_crawl["base"] + name in pages, f"{name} is not reachable from the student index"
    assert all(info["status"] == 200 for info in pages.values())
    assert student_crawl["outside"] == [] and student_crawl["errors"] == [], (student_crawl["outside"], student_crawl["errors"])
    assert sum(len(info["dropdowns"]) for info in pages.values()) >= 20  # every notebook's hints
    assert not any(any(info["dropdowns"]) for info in pages.values()), "a hint is open before the reader asks for it"


def test_student_edition_math_is_typeset(student_served, browser_context):
    page = browser_context.new_page()
    page.goto(student_served + MATH_PAGE, wait_until="networkidle")
    _typeset(page)
    spans = page.eval_on_selector_all(".math", "els => els.length")
    rendered = page.eval_on_selector_all("mjx-container", "els => els.length")
    errors = page.eval_on_selector_all("mjx-merror", "els => els.map(e => e.textContent)")
    page.close()
    assert spans > 0 and rendered >= spans and not errors, (spans, rendered, errors[:5])


def test_syllabus_gives_every_exercise_its_kind_and_minutes():
    # each master's exercises, by label, in its syllabus row as "N.k ... (kind, ~M min)"
    import re

    _, rows = syllabus.read_syllabus(ROOT / "course" / "syllabus.md")
    by_number = {row.number: row for row in rows}
    for master in sorted(MASTERS.glob("*.ipynb")):
        labels = [release.check_cell_exercise(c.source) for c in nbformat.read(master, as_version=4).cells
                  if "check" in c.metadata.get("tags", [])]
        text = by_number[master.name[:2]].exercises
        for label in labels:
            entry = re.search(rf"(?:^|; ){re.escape(label)} [^;]*?\((derive|implement|apply), ~\d+ min\)", text)
            assert entry, f"syllabus row {master.name[:2]}: exercise {label} has no '(kind, ~N min)'"
