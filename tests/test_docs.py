"""The docs site builds with warnings as errors and opens from disk without the network.

The site is built once per session into a temporary folder with the tutorial left
unexecuted (``RENDEZVOUS_DOCS_EXECUTE=off``; ``tests/test_tutorial.py`` executes it, and
``make docs`` does both), in about 45 s on 2 busy cores. The checks: zero warnings; no
page, stylesheet or script loads anything over http(s) (links to papers are fine);
the CLI reference shows every subcommand of the real parser with its description;
the field reference shows every field of the schema the validator reads; the README
and docs name no issue numbers.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

from rendezvous.cli import build_parser
from rendezvous.scenario.reference import field_tables

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

pytest.importorskip("sphinx")
pytest.importorskip("myst_nb")
pytest.importorskip("furo")
pytest.importorskip("sphinxarg")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("docs-html")
    env = dict(os.environ, RENDEZVOUS_DOCS_EXECUTE="off", PYTHONPATH=str(ROOT),
               MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(out / ".doctrees"), str(DOCS), str(out)],
        capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    warnings = [ln for ln in proc.stderr.splitlines() if "WARNING" in ln or "ERROR" in ln]
    assert proc.returncode == 0 and not warnings, proc.stderr[-4000:]
    return out


LOADING = {  # tag -> the attributes whose URL the browser fetches on its own
    "script": ("src",), "link": ("href",), "img": ("src", "srcset"), "source": ("src", "srcset"),
    "video": ("src", "poster"), "audio": ("src",), "iframe": ("src",), "embed": ("src",),
    "object": ("data",), "input": ("src",), "track": ("src",),
}
REMOTE = re.compile(r"^\s*(https?:)?//", re.I)


class _Loads(HTMLParser):
    def __init__(self):
        super().__init__()
        self.remote: list[str] = []

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if value and name in LOADING.get(tag, ()) and REMOTE.search(value):
                self.remote.append(f"<{tag} {name}={value}>")
            if value and name == "style" and re.search(r"url\(\s*['\"]?(https?:)?//", value):
                self.remote.append(f"<{tag} style={value}>")


CSS_REMOTE = re.compile(r"(url\(\s*['\"]?(https?:)?//|@import\s+(url\()?['\"]?(https?:)?//)", re.I)
JS_REMOTE = re.compile(
    r"(fetch|import|importScripts|XMLHttpRequest|open|new\s+URL|\.src\s*=|\.href\s*=)"
    r"\s*\(?\s*['\"`](https?:)?//", re.I)


def remote_loads(site: Path) -> list[str]:
    """Every place in the built site that makes the browser fetch over the network."""
    found = []
    for path in site.rglob("*"):
        if path.suffix == ".html":
            parser = _Loads()
            parser.feed(path.read_text(errors="replace"))
            found += [f"{path.relative_to(site)}: {r}" for r in parser.remote]
            text = path.read_text(errors="replace")
            for block in re.findall(r"<style[^>]*>(.*?)</style>", text, re.S | re.I):
                found += [f"{path.relative_to(site)}: <style> {m.group(0)}"
                          for m in CSS_REMOTE.finditer(block)]
        elif path.suffix == ".css":
            found += [f"{path.relative_to(site)}: {m.group(0)}"
                      for m in CSS_REMOTE.finditer(path.read_text(errors="replace"))]
        elif path.suffix == ".js":
            found += [f"{path.relative_to(site)}: {m.group(0)}"
                      for m in JS_REMOTE.finditer(path.read_text(errors="replace"))]
    return found


@pytest.mark.slow
def test_the_site_builds_and_fetches_nothing(site):
    for page in ("index", "getting-started", "tutorial", "reference/cli", "reference/fields",
                 "reference/run-contract", "design", "results/claims", "howto/envs"):
        assert (site / f"{page}.html").is_file(), page
    assert remote_loads(site) == []
    assert not list(site.rglob("*.woff*")), "web fonts"
    index = (site / "index.html").read_text()
    assert "mathjax" not in index.lower() and "paper.gif" in index
    assert 'href="https://arxiv.org/abs/1402.5639"' in index  # a link is no load


def test_the_scan_finds_remote_loads(tmp_path):
    (tmp_path / "a.html").write_text(
        '<html><head><script src="https://cdn.example/x.js"></script>'
        '<link rel="stylesheet" href="//fonts.example/f.css"></head>'
        '<body><a href="https://arxiv.org/abs/1402.5639">paper</a>'
        '<img src="_images/local.png"><div style="background: url(https://x/y.png)"></div>'
        '</body></html>')
    (tmp_path / "b.css").write_text("@import url('https://fonts.example/css');\n"
                                    "a { background: url(../img/local.svg) }")
    (tmp_path / "c.js").write_text('// see https://example.org\nfetch("https://api.example/x")')
    found = remote_loads(tmp_path)
    assert len(found) == 5 and not [f for f in found if "arxiv" in f or "local" in f]


def _text(page: str) -> str:
    """A page's text as a reader sees it (tags dropped, entities decoded, spaces joined)."""
    import html

    text = html.unescape(re.sub(r"<[^>]+>", "", page))
    return re.sub(r"[ \t]+", " ", text)


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_subcommand_has_a_description():
    subs = _subcommands()
    assert len(subs) >= 9
    for name, p in subs.items():
        assert p.description and len(p.description) > 30, name


@pytest.mark.slow
def test_the_cli_reference_shows_every_subcommand(site):
    text = _text((site / "reference" / "cli.html").read_text())
    for name, p in _subcommands().items():
        assert f"rendezvous {name} [-h]" in text, name
        assert " ".join(p.description.replace("`", "").split()[:8]) in text, name
        for action in p._actions:
            if isinstance(action, argparse._HelpAction):
                continue  # sphinx-argparse leaves -h out (the usage line shows it)
            for opt in action.option_strings:
                assert f"{opt}\n" in text or f"{opt} " in text, (name, opt)
    assert "–engine" not in text  # help text keeps its double hyphens (no smart quotes)


@pytest.mark.slow
def test_the_field_reference_shows_every_field(site):
    text = (site / "reference" / "fields.html").read_text()
    rows = [r for t in field_tables() for r in t.rows]
    for r in rows:
        assert f">{r.path}<" in text, r.path
    assert text.count('class="scenario-fields') == len(field_tables())


def test_readme_and_docs_name_no_issue_numbers():
    pages = [ROOT / "README.md", *DOCS.rglob("*.md"), DOCS / "tutorial.ipynb"]
    bad = [f"{p.relative_to(ROOT)}: {m.group(0)}" for p in pages
           for m in re.finditer(r"\bissues? \d+|\bissue #\d+|#\d{2,}\b", p.read_text())]
    assert bad == []


def test_no_line_of_a_page_is_a_myst_comment():
    """MyST drops a line that starts with ``%`` as a comment: a paragraph wrapped before a
    percent sign ("sin 3.1" / "%, atan2 2.9 %") lost the rest of its line on the site."""
    pages = [p for p in DOCS.rglob("*.md")
             if not {"_build", "jupyter_execute"} & set(p.relative_to(DOCS).parts)]
    bad = [f"{p.relative_to(ROOT)}:{k}: {line[:60]}" for p in pages
           for k, line in enumerate(p.read_text().splitlines(), 1) if line.startswith("%")]
    assert bad == []
