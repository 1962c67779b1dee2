"""Markdown -> HTML for the report (`report.write_report` writes both): markdown-it-py, with
CommonMark plus the GFM pipe-table rule, so the HTML says what the Markdown says, as any
Markdown viewer would show it. Raw HTML in the text is escaped, never passed on (run names
and error texts reach the page as text); images load lazily; list tags are compact.
"""

from __future__ import annotations

import html

from markdown_it import MarkdownIt
from markdown_it.renderer import RendererHTML

__all__ = ["markdown_to_html"]


def _compact(self, tokens, idx, options, env) -> str:
    """A list tag without the line break markdown-it puts after it: ``<ul><li>a</li></ul>``."""
    return self.renderToken(tokens, idx, options, env).rstrip("\n")


def _lazy_image(self, tokens, idx, options, env) -> str:
    """An ``<img>`` that the browser loads only when it scrolls into view."""
    tokens[idx].attrSet("loading", "lazy")
    return RendererHTML.image(self, tokens, idx, options, env)


def _markdown_parser() -> MarkdownIt:
    """CommonMark plus GFM pipe tables; raw HTML in the text is escaped, never passed on."""
    md = MarkdownIt("commonmark", {"html": False, "xhtmlOut": False}).enable("table")
    for rule in ("bullet_list_open", "ordered_list_open", "list_item_close"):
        md.add_render_rule(rule, _compact)
    md.add_render_rule("image", _lazy_image)
    return md


def markdown_to_html(md: str, title: str = "softsense report") -> str:
    """Convert Markdown (the report's: headings, paragraphs, bullet lists, pipe tables,
    images, links, bold, italics, code spans) into a standalone HTML page.

    The body is rendered by markdown-it-py (CommonMark with the GFM table rule); raw HTML in
    ``md`` is shown as text. The page adds a title and a small inline style sheet.
    """
    body = _markdown_parser().render(md).rstrip("\n")
    style = (
        "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;"
        "color:#222}table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #ccc;"
        "padding:4px 8px;text-align:center}th{background:#f3f3f3}img{max-width:100%}"
        "td img{max-width:260px}code{background:#f3f3f3;padding:0 3px}"
    )
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{style}</style>\n</head>\n<body>\n"
        + body
        + "\n</body>\n</html>\n"
    )
