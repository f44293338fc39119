"""The documentation beside the code.

``make docs`` builds docs/ into a static site with mkdocs (material theme) in strict mode,
where every link to a page, a file or an anchor that does not exist is an error. These tests
build it for real, check the built site's links once more from the HTML (every ``href`` and
``src`` to a local file, every ``#anchor``), and show that a broken link does fail.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

ROOT = Path(__file__).resolve().parents[1]
MKDOCS = [sys.executable, "-m", "mkdocs", "build", "--strict"]


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for key, value in attrs:
            if key in ("href", "src") and value:
                self.links.append(value)
            if key in ("id", "name") and value:
                self.ids.add(value)


def _parse(path: Path) -> _Links:
    p = _Links()
    p.feed(path.read_text(errors="replace"))
    return p


def broken_links(site: Path) -> list[str]:
    """Every local link of the built site whose file or anchor does not exist (404.html is
    left out: a server shows it at any address, so mkdocs writes its links from the root)."""
    pages = {p: _parse(p) for p in site.rglob("*.html")}
    bad = []
    for page, parsed in pages.items():
        if page.name == "404.html":
            continue
        for link in parsed.links:
            url = urlparse(link)
            if url.scheme or url.netloc or link.startswith(("mailto:", "data:")):
                continue
            target = page if not url.path else (page.parent / unquote(url.path)).resolve()
            if target.is_dir():
                target = target / "index.html"
            if not target.exists():
                bad.append(f"{page.relative_to(site)}: {link} (no such file)")
                continue
            if url.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else _parse(target).ids
                if unquote(url.fragment) not in ids:
                    bad.append(f"{page.relative_to(site)}: {link} (no such anchor)")
    return bad


def _build(src: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*MKDOCS, "-f", str(src / "mkdocs.yml"), "-d", str(site)],
                          capture_output=True, text=True, cwd=src,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("site")
    res = _build(ROOT, out)
    assert res.returncode == 0, res.stderr
    return out


def test_the_site_builds_with_every_page(site: Path):
    pages = {p.parent.name for p in site.rglob("index.html") if p.parent != site}
    assert {"design", "fmus", "native", "reproduction", "campaigns", "battery", "tool-users",
            "development", "commands", "api"} <= pages
    home = (site / "index.html").read_text()
    assert "make demo" in home and "make test" in home  # the README is the front page
    assert "include-markdown" not in home


def test_no_link_of_the_built_site_is_broken(site: Path):
    assert broken_links(site) == []


def test_the_interface_table_is_in_the_site(site: Path):
    page = (site / "fmus" / "index.html").read_text()
    assert "RobustAdaptiveController" in page and "<table>" in page


def test_the_api_reference_documents_every_public_name(site: Path):
    """racfmu's __all__ is the public API: each name imports from racfmu, is the object of
    the module docs/api.md names for it, and the built page has its heading with its
    docstring (mkdocstrings read it); the page names nothing that is not public."""
    import importlib
    import re

    import racfmu

    page = (site / "api" / "index.html").read_text()
    text = (ROOT / "docs" / "api.md").read_text()
    documented = re.findall(r"^::: (racfmu\.\S+)$", text, re.M)
    public = [n for n in racfmu.__all__ if n != "__version__"]
    by_name = {path.rsplit(".", 1)[1]: path for path in documented}
    assert sorted(by_name) == sorted(public)
    for name, path in by_name.items():
        module, attr = path.rsplit(".", 1)
        obj = getattr(racfmu, name)
        assert getattr(importlib.import_module(module), attr) is obj, name
        assert f'id="{path}"' in page, name
        words = " ".join((obj.__doc__ or "").replace("`", "").split()[:3])
        shown = " ".join(re.sub(r"<[^>]+>", " ", page).split())
        assert words and words in shown, (name, words)


def test_a_broken_link_fails_the_build(tmp_path: Path):
    """The same docs with one link to a missing anchor and one to a missing page: mkdocs
    --strict refuses them, and so does the HTML check (on a page written by hand)."""
    src = tmp_path / "src"
    src.mkdir()
    shutil.copytree(ROOT / "docs", src / "docs")
    shutil.copy2(ROOT / "mkdocs.yml", src / "mkdocs.yml")
    shutil.copy2(ROOT / "README.md", src / "README.md")
    (src / "fmu_src").symlink_to(ROOT / "fmu_src")  # (the API page's docstrings)
    page = src / "docs" / "battery.md"
    page.write_text(page.read_text() + "\nSee [nowhere](design.md#no-such-section).\n")
    res = _build(src, tmp_path / "site1")
    assert res.returncode != 0 and "no-such-section" in res.stderr
    page.write_text(page.read_text() + "\nSee [missing](missing.md).\n")
    res = _build(src, tmp_path / "site2")
    assert res.returncode != 0 and "missing.md" in res.stderr

    site = tmp_path / "hand"
    (site / "a").mkdir(parents=True)
    (site / "index.html").write_text('<a href="a/">a</a><a href="a/#x">x</a><a href="b.html">b'
                                     '</a><a href="https://example.org/">e</a>')
    (site / "a" / "index.html").write_text('<h1 id="y">a</h1><a href="../index.html">up</a>')
    assert broken_links(site) == ["index.html: a/#x (no such anchor)",
                                  "index.html: b.html (no such file)"]


def test_readme_is_the_front_page_and_short():
    text = (ROOT / "README.md").read_text()
    assert text.count("\n") <= 150
    assert "make demo" in text and "make test" in text
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert (ROOT / target).exists(), target
