"""The project speaks of itself alone: no development history and no machine paths.

Scans every tracked text file and the metadata of every shipped `.pt` / `.json` for numbered work
periods or tickets, references to files outside the repository, and absolute paths of a machine.
The scanner is tested on planted phrases first, so a pattern that stopped matching would fail here.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
THIS = Path(__file__).resolve()

#: (label, pattern) pairs; case-insensitive
PATTERNS: list[tuple[str, re.Pattern[str]]] = [
    (label, re.compile(rx, re.IGNORECASE))
    for label, rx in [
        ("numbered work period", r"\bsessions?[ _-]?\d"),
        ("ticket number", r"\b(?:issues?|tickets?)[ _-]?#?\d"),
        ("ticket", r"\bticket"),
        ("work period", r"\bwork period"),
        ("outside document", r"\b(?:the brief|design card|DESIGN\.md|alg\.md|STYLE\.md)\b"),
        ("outside folder", r"(?:\.\./|\b)shared/(?:paper|reference|data|DESIGN|STYLE|hooks)"),
        ("absolute path", r"(?<![\w.~-])/(?:work|root|home|Users|mnt|tmp)/[\w.-]"),
    ]
]

TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".json", ".sh", ".xml", ".cfg", ".yaml", ".yml",
                 ".csv", ".ini", ""}  # fmt: skip


def scan_text(text: str) -> list[str]:
    """Labels and excerpts of every forbidden phrase in `text`."""
    found = []
    for label, pattern in PATTERNS:
        for m in pattern.finditer(text):
            found.append(f"{label}: {text[max(0, m.start() - 30):m.end() + 30]!r}")
    return found


def _strings(obj) -> list[str]:
    """Every string inside a nested dict/list/tuple (checkpoint metadata)."""
    if isinstance(obj, str):
        return [obj]
    if isinstance(obj, dict):
        return [s for k, v in obj.items() for s in _strings(k) + _strings(v)]
    if isinstance(obj, (list, tuple)):
        return [s for v in obj for s in _strings(v)]
    return []


def scan_checkpoint(path: Path) -> list[str]:
    """Forbidden phrases in the non-tensor content of a shipped torch checkpoint."""
    import torch

    obj = torch.load(path, map_location="cpu", weights_only=True)
    return [hit for s in _strings(obj) for hit in scan_text(s)]


def scan_tree(root: Path, files: list[Path]) -> dict[str, list[str]]:
    """Path (relative to `root`) -> findings, for each file with any."""
    out: dict[str, list[str]] = {}
    for path in files:
        if path.resolve() == THIS or not path.is_file():
            continue
        if path.suffix == ".pt":
            hits = scan_checkpoint(path)
        elif path.suffix in TEXT_SUFFIXES:
            try:
                hits = scan_text(path.read_text(encoding="utf-8"))
            except UnicodeDecodeError:
                continue
        else:
            continue
        if hits:
            out[str(path.relative_to(root))] = hits
    return out


def tracked_files(root: Path) -> list[Path]:
    names = subprocess.run(["git", "-C", str(root), "ls-files", "-z"], capture_output=True,
                           check=True).stdout.decode().split("\0")  # fmt: skip
    return [root / n for n in names if n]


@pytest.mark.parametrize("planted", [
    "measured in session 3 with the toy base",
    "see issue 5 for the target",
    "as the design card says",
    "notes in ../shared/reference/dsrl.md",
    "base from /work/main/runs/base_qsm/model.pt",
    "saved to /root/socnav/runs",
])  # fmt: skip
def test_scanner_finds_planted_phrases(tmp_path, planted):
    clean = tmp_path / "clean.md"
    clean.write_text("DSRL keeps the base's success rate (paper Sec. V); runs/demo/metrics.json\n")
    assert scan_tree(tmp_path, [clean]) == {}
    bad = tmp_path / "notes.json"
    bad.write_text(json.dumps({"command": planted}))
    assert list(scan_tree(tmp_path, [clean, bad])) == ["notes.json"]


def test_scanner_reads_checkpoint_metadata(tmp_path):
    torch = pytest.importorskip("torch")
    path = tmp_path / "policy.pt"
    torch.save({"weights": torch.zeros(2), "metadata": {"source": "/home/me/runs/x"}}, path)
    assert list(scan_tree(tmp_path, [path])) == ["policy.pt"]
    torch.save({"weights": torch.zeros(2), "metadata": {"source": "runs/x"}}, path)
    assert scan_tree(tmp_path, [path]) == {}


def test_repository_has_no_history_or_machine_paths():
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    findings = scan_tree(ROOT, tracked_files(ROOT))
    report = "\n".join(f"{p}: {h[0]} (+{len(h) - 1} more)" for p, h in sorted(findings.items()))
    assert not findings, f"{len(findings)} files speak of development history or machine paths:\n{report}"
