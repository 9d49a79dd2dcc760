"""MkDocs hook: docstrings' doctest examples (``>>>`` lines and their output) shown as code.

The docstrings follow the standard library's convention, where an example is a paragraph
of ``>>>`` lines; as Markdown such a paragraph would be prose (``f[0]["cap"]`` even reads
as a reference link). This turns each one into a ``pycon`` fenced block before Markdown
sees it, for the pages and for the API reference mkdocstrings renders from the docstrings.
"""

from __future__ import annotations

from markdown import Extension
from markdown.preprocessors import Preprocessor
from mkdocs.plugins import event_priority


class _Doctests(Preprocessor):
    """Fence every run of lines that starts with ``>>>`` and ends at a blank line."""

    def run(self, lines: list[str]) -> list[str]:
        out: list[str] = []
        fenced = in_example = False
        for line in lines:
            if line.lstrip().startswith("```"):
                fenced = not fenced
            if not fenced and not in_example and line.startswith(">>>"):
                out.append("```pycon")
                in_example = True
            elif in_example and not line.strip():
                out.append("```")
                in_example = False
            out.append(line)
        if in_example:
            out.append("```")
        return out


class DoctestExtension(Extension):
    def extendMarkdown(self, md) -> None:  # noqa: N802 (Markdown's name)
        md.preprocessors.register(_Doctests(md), "asqrl_doctests", 40)  # before fenced code (25)


@event_priority(100)  # before mkdocstrings reads the extensions for the docstrings it renders
def on_config(config):
    config.markdown_extensions.append(DoctestExtension())
    return config
