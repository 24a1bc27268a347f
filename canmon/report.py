"""Sections of a generated document that different scripts write.

``docs/results.md`` is written by ``canmon evaluate`` as a whole, and by ``canmon campaign`` and
``tools/studies/model_errors.py`` one marked section each (``<!-- NAME:begin -->`` ... ``<!-- NAME:end -->``).
Each script rewrites only its own part; ``canmon evaluate`` keeps the others' sections.
"""

from __future__ import annotations

import re
from pathlib import Path

_SECTION = re.compile(r"<!-- (?P<name>[a-z0-9-]+):begin -->.*?<!-- (?P=name):end -->", re.S)


def write_section(path: Path, name: str, text: str) -> None:
    """Put ``text`` into the section ``name`` of ``path`` (replacing it, or appended at the end)."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    old = path.read_text() if path.exists() else ""
    block = f"{begin}\n{text}\n{end}"
    if begin in old and end in old:
        new = re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: block, old, flags=re.S)
    else:
        new = old.rstrip() + "\n\n" + block + "\n"
    path.write_text(new)


def sections(text: str) -> list[str]:
    """The marked sections of ``text``, markers included, in order."""
    return [m.group(0) for m in _SECTION.finditer(text)]


def with_sections_of(new_text: str, old_path: Path) -> str:
    """``new_text`` followed by the marked sections of the file it replaces that it lacks."""
    old = old_path.read_text() if old_path.exists() else ""
    kept = [m.group(0) for m in _SECTION.finditer(old) if f"<!-- {m.group('name')}:begin -->" not in new_text]
    return new_text.rstrip() + "\n" + "".join(f"\n{s}\n" for s in kept) if kept else new_text
