"""Generated documents: each script rewrites its own marked section and keeps the others'."""

from __future__ import annotations

from pathlib import Path

from canmon.report import sections, with_sections_of, write_section


def test_a_section_is_appended_then_replaced_in_place(tmp_path: Path) -> None:
    doc = tmp_path / "results.md"
    doc.write_text("# Results\n\nby hand\n")
    write_section(doc, "campaign", "first")
    write_section(doc, "model-errors", "errors")
    write_section(doc, "campaign", "second")
    text = doc.read_text()
    assert text.startswith("# Results\n\nby hand\n")
    assert "first" not in text and text.count("<!-- campaign:begin -->") == 1
    assert text.index("second") < text.index("errors")  # replaced where it was
    assert sections(text) == ["<!-- campaign:begin -->\nsecond\n<!-- campaign:end -->",
                              "<!-- model-errors:begin -->\nerrors\n<!-- model-errors:end -->"]


def test_a_rewrite_of_the_whole_document_keeps_the_sections_it_lacks(tmp_path: Path) -> None:
    doc = tmp_path / "results.md"
    doc.write_text("# old\n")
    write_section(doc, "campaign", "kept")
    write_section(doc, "model-errors", "replaced")
    new = "# new\n\n<!-- model-errors:begin -->\nfresh\n<!-- model-errors:end -->\n"
    text = with_sections_of(new, doc)
    assert text.startswith("# new") and "# old" not in text
    assert "kept" in text and "fresh" in text and "replaced" not in text
    assert with_sections_of("# new\n", tmp_path / "missing.md") == "# new\n"
