"""The documentation: a short README with the two commands, and the site in docs/ (MkDocs).

The site is built strictly (any warning fails) where the ``docs`` extra is installed, every
relative link and image of the built pages must resolve, and Debian's chromium must render the
home page and the API reference; each of these is skipped, with its reason, where its tool is
missing (``.ci/run`` installs both).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

from conftest import REPO

DOCS = REPO / "docs"
README_MAX_BYTES = 12 * 1024


def test_readme_is_short_and_holds_the_two_commands():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    assert len(text.encode()) <= README_MAX_BYTES, f"README.md is {len(text.encode())} bytes"
    first_block = re.search(r"```bash\n(.*?)```", text, re.S).group(1)
    assert "make shards TECHNIQUE=random_phoneme" in first_block and "make test" in first_block
    for target in re.findall(r"\]\((docs/[^)#]+)", text):
        assert (REPO / target).is_file(), f"README.md links {target}, which does not exist"


# text that sends a reader to a section: README "Spatialize", docs/stages.md "High band" (with or
# without a comma, the quotes straight or curly, over a line break with a comment's "# ")
_SECTION_REF = re.compile(r'(?<![\w/"\'.])(README(?:\.md)?|docs/[\w-]+\.md)(?:,\s*|\s+)(?:#\s*)?["\u201c]([A-Z][^"\u201d\n]*(?:\n#?\s*[^"\u201d\n]+)?)["\u201d]')
_REF_SOURCES = ("augment", "ovaug_train", "pipelines", "manifests", "docs", "bench", "tests")


def _sections(page: Path) -> set[str]:
    """The headings and bold run-in headings (``**High band** (...)``) of a markdown page."""
    text = page.read_text(encoding="utf-8")
    heads = {h.strip() for h in re.findall(r"^#+\s+(.+)$", text, re.M)}
    heads |= {b.strip().rstrip(".") for b in re.findall(r"\*\*([^*]+?)\*\*", text)}
    return {re.sub(r"\s+", " ", h) for h in heads}


def test_references_to_a_named_section_find_it():
    """A "see README 'X'" in the code, pipelines or docs names a heading (or a bold run-in
    heading) that exists in that page: sections move out of the README into docs/."""
    files = [REPO / "README.md", REPO / "Makefile"]
    for d in _REF_SOURCES:
        files += [f for f in (REPO / d).rglob("*") if f.suffix in (".py", ".md", ".toml") and f.is_file()]
    dead = []
    for f in files:
        if f.name == "test_docs.py":
            continue
        text = f.read_text(encoding="utf-8", errors="replace")
        for page, name in _SECTION_REF.findall(text):
            target = REPO / (page if page.endswith(".md") else "README.md")
            name = re.sub(r"\s+", " ", re.sub(r"\n#?", " ", name)).strip()
            if not target.is_file() or not any(name == h or h.startswith(name) for h in _sections(target)):
                dead.append(f"{f.relative_to(REPO)}: {page} \"{name}\"")
    assert not dead, "references to sections that do not exist:\n" + "\n".join(dead)


def test_every_page_is_in_the_navigation_and_every_entry_exists():
    nav = re.findall(r"^\s+- [^:]+: (\S+\.md)\s*$", (REPO / "mkdocs.yml").read_text(), re.M)
    pages = sorted(p.name for p in DOCS.glob("*.md"))
    assert sorted(nav) == pages, f"nav {sorted(nav)} vs docs/ {pages}"


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.found: list[str] = []

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ("href", "src") and value:
                self.found.append(value)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[docs]')")
    pytest.importorskip("mkdocstrings", reason="mkdocstrings is not installed (pip install -e '.[docs]')")
    out = tmp_path_factory.mktemp("site")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(REPO / "mkdocs.yml"),
                        "-d", str(out)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "WARNING" not in r.stderr, r.stderr[-3000:]
    return out


def test_docs_build_strictly_with_no_broken_links_or_images(site):
    pages = sorted(p for p in site.glob("*.html") if p.name != "404.html")  # 404: root-absolute, for a server
    assert {p.stem for p in pages} >= {p.stem for p in DOCS.glob("*.md")}
    broken = []
    for page in pages:
        parser = _Links()
        parser.feed(page.read_text(encoding="utf-8"))
        for link in parser.found:
            u = urlparse(link)
            if u.scheme or u.netloc or link.startswith(("#", "mailto:", "javascript:")):
                continue
            target = (page.parent / unquote(u.path)).resolve()
            if u.path and not target.exists():
                broken.append(f"{page.name}: {link}")
    assert not broken, broken[:10]


def test_the_api_reference_documents_the_public_functions(site):
    api = (site / "api.html").read_text(encoding="utf-8")
    for name in ("OnTheFly", "epoch_positions", "ShardSet", "pair_plausibility", "render_sample"):
        assert name in api, f"api.html does not document {name}"


def test_chromium_renders_the_site(site, tmp_path):
    chromium = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)),
                    None)
    if chromium is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium)")
    for page, must in (("index.html", "Your own recordings"), ("api.html", "epoch_positions")):
        r = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path}",
                            "--dump-dom", (site / page).as_uri()], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr[-2000:]
        assert must in r.stdout, f"{page}: rendered DOM lacks {must!r}"
        assert 'class="navbar' in r.stdout and "bootstrap.bundle.min.js" in r.stdout, f"{page}: no navigation bar"
