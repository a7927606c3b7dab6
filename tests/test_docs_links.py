"""Every relative link and image in the README, docs/ and the results READMEs points at a file
that exists (a renamed figure or page breaks this test, not a reader's click)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
            *sorted((ROOT / "results").glob("**/README.md"))]


def broken(page: Path) -> list[str]:
    out = []
    for target in LINK.findall(page.read_text()):
        if target.startswith(("http://", "https://", "mailto:", "#")):
            continue
        if not (page.parent / target.split("#")[0]).exists():
            out.append(target)
    return out


def test_relative_links_resolve(tmp_path: Path) -> None:
    assert len(pages()) > 10
    assert {str(p.relative_to(ROOT)): broken(p) for p in pages() if broken(p)} == {}
    page = tmp_path / "page.md"  # the check itself: a missing target is reported
    page.write_text("see [there](missing.md) and ![fig](img/x.png), not [web](https://x.org)")
    assert broken(page) == ["missing.md", "img/x.png"]
