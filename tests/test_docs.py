"""The README's and the documentation site's commands, code and links must keep working.

The site's pages are the Markdown files under docs/ (mkdocs.yml); ``mkdocs build --strict`` in
.ci/run checks their links, anchors and navigation. The README lives outside the site, so its
links are checked here.
"""

import contextlib
import io
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).parents[1]
README = (ROOT / "README.md").read_text()
PAGES = {path: path.read_text() for path in sorted((ROOT / "docs").rglob("*.md"))}
EVERYTHING = {ROOT / "README.md": README, **PAGES}


def test_library_example_runs():
    code = re.search(r"```python\n(.*?)```", PAGES[ROOT / "docs" / "library.md"], re.S).group(1)
    rng = np.random.default_rng(0)
    raw = rng.random((500, 2))
    namespace = {"raw_features": raw, "demo_rows": raw[np.argsort(-raw[:, 1])[:10]]}
    exec(compile(code, "docs/library.md", "exec"), namespace)
    assert namespace["detection"].underspecified == ("laptop",)
    assert np.allclose(namespace["both"][0], namespace["theta"], rtol=1e-10)  # a batch gives each run's own θ
    assert namespace["theta"][0] == 0.0 and not np.allclose(namespace["both"][1], namespace["theta"])


def test_every_documented_subcommand_exists():
    documented = {command for text in EVERYTHING.values() for command in re.findall(r"^asq (\w+)", text, re.M)}
    assert {"demo", "detect", "experiment", "study", "stats", "demos", "learn", "rollout"} <= documented
    for command in documented:
        result = subprocess.run([sys.executable, "-m", "asqrl.cli", command, "--help"], capture_output=True, text=True)
        assert result.returncode == 0, command


def _command_lines(text: str) -> list[str]:
    """Every ``asq ...`` line of the fenced code blocks, continuation lines joined, comments cut."""
    lines = []
    for block in re.findall(r"^```(?:sh|bash)?\n(.*?)^```", text, re.M | re.S):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            if line.startswith("asq "):
                lines.append(line.split("  #")[0].split(" # ")[0])
            elif lines and re.match(r"\s+[\[-]", line) and lines[-1] is not None:
                lines[-1] += " " + line.strip()  # a usage synopsis continued on the next line
            else:
                lines.append(None)
    return [line for line in lines if line]


def _help(words: tuple[str, ...], cache: dict) -> str:
    if words not in cache:
        from asqrl.cli import main

        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert main([*words, "--help"]) == 0, words
        cache[words] = out.getvalue()
    return cache[words]


def test_every_documented_command_line_names_options_that_exist():
    cache: dict = {}
    checked = 0
    for path, text in EVERYTHING.items():
        for line in _command_lines(text):
            tokens = line.split()[1:]
            words = (tokens[0],)
            for token in tokens[1:]:  # subcommands: `asq study serve`, `asq demos import`
                if token not in re.findall(r"^ {4}([a-z][\w-]*)(?:\s|$)", _help(words, cache), re.M):
                    break
                words += (token,)
            text_of_help = _help(words, cache)
            for flag in re.findall(r"(?<![\w-])--[a-z][\w-]*", line):
                assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", text_of_help), \
                    f"{path.relative_to(ROOT)}: `asq {' '.join(words)}` has no {flag} ({line})"
            checked += 1
    assert checked >= 40  # the README's examples and every page's synopses


def _slug(heading: str) -> str:
    """The anchor GitHub and MkDocs' toc give a heading (lower case, punctuation dropped, spaces as -)."""
    text = re.sub(r"[`*]", "", heading).strip().lower()
    return re.sub(r"\s+", "-", re.sub(r"[^\w\s-]", "", text))


def test_the_readmes_links_resolve():
    links = re.findall(r"\]\(([^)\s]+)\)", README)
    assert len(links) >= 10
    for link in links:
        if re.match(r"\w+://", link):
            continue
        target, _, anchor = link.partition("#")
        path = ROOT / target
        assert path.exists(), link
        if anchor:
            headings = re.findall(r"^#+ (.*)$", re.sub(r"^```.*?^```", "", path.read_text(), flags=re.M | re.S), re.M)
            assert anchor in {_slug(h) for h in headings}, link


def test_the_readme_stays_short_and_the_site_has_every_page():
    assert len(README.splitlines()) <= 250
    nav = (ROOT / "mkdocs.yml").read_text()
    for path in PAGES:
        assert str(path.relative_to(ROOT / "docs")) in nav, path  # mkdocs --strict would warn; this says which
