"""MkDocs hook: the home page is the repository's README, with its links rewritten for the site.

`docs/index.md` holds the line `<!-- README.md -->`; this hook puts the README's text in its
place. A README link into `docs/` (`docs/design.md#units`) becomes a link relative to the site
(`design.md#units`); a link to a file of the repository outside `docs/` (not part of the site)
becomes its text followed by the path in code. A link whose target does not exist is left as it
is, so that `mkdocs build --strict` reports it. Code spans and fenced code blocks are untouched.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

MARKER = "<!-- README.md -->"

# fenced code blocks and inline code spans: copied through unchanged
_CODE = re.compile(r"^(```|~~~).*?^\1[^\n]*$|(`+)(?:.|\n)*?(?<!`)\2(?!`)", re.M | re.S)
# [text](target) and ![alt](target), target without spaces; an optional title is kept
_LINK = re.compile(r"(!?)\[([^\]\n]*)\]\(([^)\s]+)((?:\s+\"[^\"]*\")?)\)")
_EXTERNAL = re.compile(r"^([a-z][a-z0-9+.-]*:|#|/)", re.I)


def rewrite_links(text: str, root: Path, docs: str = "docs") -> str:
    """Rewrite the relative links of `text` (Markdown at `root`) for a site built from `root/docs`."""

    def link(m: re.Match[str]) -> str:
        bang, label, target, title = m.groups()
        if _EXTERNAL.match(target):
            return m.group(0)
        path, _, anchor = target.partition("#")
        if not (root / path).exists():
            return m.group(0)  # broken: left for mkdocs to report
        parts = Path(path).parts
        if parts and parts[0] == docs and len(parts) > 1:
            new = Path(*parts[1:]).as_posix() + (f"#{anchor}" if anchor else "")
            return f"{bang}[{label}]({new}{title})"
        return f"{label} (`{path}`)" if label and label != f"`{path}`" else f"`{path}`"

    out, last = [], 0
    for code in _CODE.finditer(text):
        out.append(_LINK.sub(link, text[last:code.start()]))
        out.append(code.group(0))
        last = code.end()
    out.append(_LINK.sub(link, text[last:]))
    return "".join(out)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """Replace the marker line of the home page by the README with rewritten links."""
    if MARKER not in markdown:
        return markdown
    root = Path(config["config_file_path"]).parent
    readme = rewrite_links((root / "README.md").read_text(encoding="utf-8"), root)
    return markdown.replace(MARKER, readme)
