"""The documents against the facts they state: the shipped model's card, the residual model's card,
the files they name and the pages they link to.

- docs/monitor.md's table of the shipped model, and of the residual model's own error, must say what
  models/canmon-production-int8.json and models/canmon-residual.json say;
- no page (README.md, docs/, the script-written results.md and benchmarks.md included) may state a
  window length other than the card's, unless its paragraph says it speaks of another model (a
  release before, a study, a build that was not shipped);
- README's headline figures must be found in the pages they cite;
- every link of README.md and docs/ points at a file (and heading) that exists, and every repository
  path named in them exists.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from canmon.monitor import MonitorConfig

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
CARD = ROOT / "models" / "canmon-production-int8.json"
RESIDUAL_CARD = ROOT / "models" / "canmon-residual.json"
# written by scripts (canmon evaluate, tools/studies/model_errors.py, make bench, make soak): not edited by hand
GENERATED = {DOCS / "results.md", DOCS / "benchmarks.md"}


def all_pages() -> list[Path]:
    return [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]


def hand_written_pages() -> list[Path]:
    return [p for p in all_pages() if p not in GENERATED]


def rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def table_after(text: str, heading: str) -> list[list[str]]:
    """The rows (cells stripped, header and rule dropped) of the first table after a heading."""
    lines = text.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == heading)
    except StopIteration:
        raise AssertionError(f"no heading {heading!r}") from None
    rows: list[list[str]] = []
    for line in lines[start + 1 :]:
        if line.startswith("#"):
            break
        if line.startswith("|"):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif rows:
            break
    if len(rows) < 3:
        raise AssertionError(f"no table under {heading!r}")
    return rows[2:]


# --- the shipped model's card ----------------------------------------------------------------------------


def card_table(card: dict, hop_s: float) -> dict[str, str]:
    """What docs/monitor.md's table of the shipped model must say, from its card."""
    fs, q, res, onnx, inp = card["feature_spec"], card["quantization"], card["residual"], card["onnx"], card["input"]
    rate, window = float(card["sample_rate_hz"]), int(card["window"])
    assert fs["window"] == window, "the card's window and its feature spec's disagree"
    tail = int(fs.get("tail", 0))
    scales = np.asarray(fs["scales"], float)
    log_spaced = len(scales) > 1 and np.allclose(scales, np.geomspace(scales[0], scales[-1], len(scales)))
    return {
        "window": f"{window} samples = {window / rate:.2f} s",
        "CWT span": f"the last {tail} samples = {tail / rate:.2f} s" if tail else "the whole window",
        "sample rate": f"{rate:g} Hz",
        "hop": f"{hop_s:g} s = {round(hop_s * rate)} samples",
        "classes": ", ".join(card["classes"]),
        "input": f"{inp['name']}, {inp['dtype']}, " + " x ".join(str(d) for d in inp["shape"]),
        "planes": ", ".join(fs["planes"]),
        "Morlet scales": f"{len(scales)}, " + (f"log-spaced from {scales[0]:g} to {scales[-1]:g}" if log_spaced
                                               else "not log-spaced"),
        "pooling": f"{fs['pooling']}, {fs['out_time']} time cells",
        "quantization": f"{q['format']}, {q['weights']} {'per-channel' if q['per_channel'] else 'per-tensor'} "
        f"weights, {q['activations']} activations; op types: {', '.join(q['op_types']) or 'none'}",
        "residual model": f"{res['file']}, a prediction every {res['step']} samples; lever model {res['lever']}",
        "file": f"{onnx['file']}, {onnx['bytes']:,} bytes, sha256 {onnx['sha256'][:12]}",
    }


def test_monitor_md_states_the_shipped_models_card() -> None:
    rows = table_after((DOCS / "monitor.md").read_text(), "## The shipped model")
    stated = {r[0]: r[1] for r in rows}
    expected = card_table(json.loads(CARD.read_text()), MonitorConfig().hop_s)
    assert stated.keys() == expected.keys(), "docs/monitor.md's table has other rows than the test checks"
    wrong = {k: (stated[k], expected[k]) for k in expected if stated[k] != expected[k]}
    assert not wrong, "docs/monitor.md disagrees with the card (stated, card): " + repr(wrong)


def residual_tails(card: dict) -> dict[str, str]:
    """Channel (or 'CH without OTHER') -> p99.9 of the 1 s mean residual in % of R, as the card has it."""
    tails = card["validation"]["tails"]
    names = card["channels"]
    table = dict(zip(tails["left_out"], tails["mean1s_p999_R"], strict=True))
    out = {}
    for other, row in table.items():
        for ch, v in zip(names, row, strict=True):
            if v is not None:
                out[ch if other == "none" else f"{ch} without {other}"] = f"{100 * v:.2f}"
    return out


def test_monitor_md_states_the_residual_models_own_error() -> None:
    rows = table_after((DOCS / "monitor.md").read_text(), "### The residual model's own error")
    card = json.loads(RESIDUAL_CARD.read_text())
    tails = residual_tails(card)
    stated = {r[0]: r[1] for r in rows}
    # every channel the learned model serves (the lever has its own model), and any "CH without OTHER"
    assert {k for k in stated if " without " not in k} == set(card["channels"]) - {"PLA"}
    for name, value in stated.items():
        assert name in tails, f"docs/monitor.md: {name!r} is not in the residual card"
        assert value == tails[name], f"docs/monitor.md: {name} {value} % of R, the residual card {tails[name]}"


# --- window lengths ---------------------------------------------------------------------------------------

# a length given as a window's (samples or seconds), with its number in group 1
WINDOW_PATTERNS = [
    re.compile(p, re.IGNORECASE)
    for p in (
        r"\b(\d+)[- ]sample (?:windows?|models?)\b",
        r"\bwindows? of (\d+) samples\b",
        r"\bW ?= ?(\d+)\b",
        r"\bwindow (\d+)\b",
        r"\b(\d+(?:\.\d+)?) s (?:windows?|models?)\b",
        r"\bwindows? of (\d+(?:\.\d+)?) s\b",
    )
]
# a paragraph that says it speaks of another model than the shipped one
OTHER_MODEL = re.compile(
    r"\brelease\b|\bstud(?:y|ies)\b|\bbuilds?\b|\bnot shipped\b|\bpaper\b|\btoy\b|\btuned\b|\boptions?\b",
    re.IGNORECASE,
)


def window_statements(text: str, window: int, rate: float) -> list[str]:
    """The window lengths a text states for the shipped model that are not its card's (``window`` samples,
    ``window / rate`` s): every match outside a paragraph that names another model."""
    ok = {f"{window}", f"{window / rate:g}", f"{window / rate:.2f}"}
    found = []
    for para in re.split(r"\n\s*\n", text):
        prose = re.sub(r"`[^`]*`|\]\([^)]*\)", " ", para)  # not the words of paths and commands
        if OTHER_MODEL.search(prose):
            continue
        for pat in WINDOW_PATTERNS:
            for m in pat.finditer(para):
                if m.group(1) not in ok:
                    found.append(m.group(0))
    return found


def test_the_window_check_can_fail() -> None:
    assert window_statements("Every hop each channel's latest 256-sample window is classified.", 512, 100.0) == [
        "256-sample window"
    ]
    assert window_statements("The shipped model reads W = 384.", 512, 100.0) == ["W = 384"]
    assert window_statements("Each channel's 2.56 s window goes to the CNN.", 512, 100.0) == ["2.56 s window"]
    assert window_statements("The W = 256 release drifted.\n\nThe shipped one reads 5.12 s windows.", 512, 100.0) == []


@pytest.mark.parametrize("page", all_pages(), ids=rel)
def test_no_page_states_another_window_for_the_shipped_model(page: Path) -> None:
    card = json.loads(CARD.read_text())
    wrong = window_statements(page.read_text(), int(card["window"]), float(card["sample_rate_hz"]))
    assert not wrong, (f"{rel(page)} states window lengths the shipped card ({card['window']} samples) does "
                       f"not have, in paragraphs that name no other model: {wrong}")


# --- README's headline figures ------------------------------------------------------------------------------

FIGURE = re.compile(r"(\d[\d,]*(?:\.\d+)?)\s?(?:%|x\b|ms\b)|(\d[\d,]*\.\d+)")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def as_number(s: str) -> str:
    return s.replace(",", "")


def test_readme_headline_figures_are_those_of_the_pages_they_cite() -> None:
    rows = table_after((ROOT / "README.md").read_text(), "## Headline results")
    for row in rows:
        what, result, source = row[0], row[1], row[-1]
        targets = [t.split("#")[0] for t in LINK.findall(source)]
        assert targets, f"README headline row {what!r} cites no page"
        cited = " ".join(as_number((ROOT / t).read_text()) for t in targets)
        for m in FIGURE.finditer(result):
            num = as_number(m.group(1) or m.group(2))
            assert re.search(rf"(?<![\d.]){re.escape(num)}(?![\d])", cited), (
                f"README headline {what!r}: {num} is not in {', '.join(targets)}")


# --- links and paths ----------------------------------------------------------------------------------------


def slug(heading: str) -> str:
    """GitHub's anchor for a heading."""
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.DOTALL)
    return {slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", text, re.MULTILINE)}


def broken_links(page: Path) -> list[str]:
    bad = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(target)
    return bad


def test_the_link_check_can_fail(tmp_path: Path) -> None:
    (tmp_path / "a.md").write_text("# A page\n\n[b](b.md), [self](#a-page), [gone](#nowhere), [c](c.md)\n")
    (tmp_path / "b.md").write_text("# B\n")
    assert broken_links(tmp_path / "a.md") == ["#nowhere", "c.md"]


@pytest.mark.parametrize("page", all_pages(), ids=rel)
def test_links_point_at_files_that_exist(page: Path) -> None:
    assert not broken_links(page), f"{rel(page)}: broken links {broken_links(page)}"


REPO_PATH = re.compile(r"(?<![\w./-])((?:canmon|tools|tests|models|docs|dbc)/[\w./-]*[\w/])")


def path_exists(p: str) -> bool:
    q = ROOT.joinpath(*p.rstrip("/").split("/"))
    return q.exists() or q.with_name(q.name + ".py").exists()  # a module, or a package that was one


def named_paths(text: str) -> set[str]:
    text = re.sub(r"https?://\S+", "", text)
    return set(REPO_PATH.findall(text))


@pytest.mark.parametrize("page", all_pages(), ids=rel)
def test_paths_named_in_the_docs_exist(page: Path) -> None:
    missing = sorted(p for p in named_paths(page.read_text()) if not path_exists(p))
    assert not missing, f"{rel(page)} names paths that do not exist: {missing}"


def test_the_lab_notebook_is_gone() -> None:
    # docs/lever.md became docs/decisions/; links to it are caught above
    assert not (DOCS / "lever.md").exists()


# --- README's commands --------------------------------------------------------------------------------------


def section(text: str, heading: str) -> str:
    """A page's text from a heading to the next heading of the same or a higher level."""
    level = heading.split(" ")[0]
    m = re.search(rf"^{re.escape(heading)}\n(.*?)(?=^#{{1,{len(level)}}} |\Z)", text, re.MULTILINE | re.DOTALL)
    assert m, f"no heading {heading!r}"
    return m.group(1)


def shell_lines(text: str) -> list[list[str]]:
    """The commands of a text's code blocks, each split as the shell would (comments and ``&`` dropped)."""
    import shlex

    commands = []
    for block in re.findall(r"```\w*\n(.*?)```", text, re.DOTALL):
        for line in block.splitlines():
            words = [w for w in shlex.split(line, comments=True) if w != "&"]
            if words:
                commands.append(words)
    return commands


def bad_canmon_commands(commands: list[list[str]]) -> list[str]:
    """The ``canmon ...`` commands that canmon's own parser refuses (an unknown command or flag, a bad value)."""
    import contextlib
    import io

    from canmon.cli import build_parser

    bad = []
    for words in commands:
        if words[0] != "canmon":
            continue
        with contextlib.redirect_stderr(io.StringIO()) as err:
            try:
                build_parser().parse_args(words[1:])
            except SystemExit:
                bad.append(" ".join(words) + ": " + err.getvalue().strip().splitlines()[-1])
    return bad


def test_the_command_check_can_fail() -> None:
    commands = shell_lines("```sh\ncanmon monitor -i socketcan --channel vcan0 &   # ok\n"
                           "canmon monitor --chanel vcan0\ncanmon emulate --fast --duraton 5\n```\n")
    assert [c[:2] for c in commands] == [["canmon", "monitor"]] * 2 + [["canmon", "emulate"]]
    assert len(bad_canmon_commands(commands)) == 2


def test_readme_live_section_says_how_to_run_on_a_real_bus() -> None:
    text = section((ROOT / "README.md").read_text(), "## Live on a CAN bus")
    commands = shell_lines(text)
    assert not bad_canmon_commands(commands), f"README's 'Live on a CAN bus': {bad_canmon_commands(commands)}"
    joined = [" ".join(c) for c in commands]
    for wanted in ("sudo ip link add dev vcan0 type vcan", "sudo ip link set up vcan0", "modprobe vcan",
                   "net.core.rmem_default", "net.core.rmem_max",
                   "canmon emulate -i socketcan -c vcan0", "canmon monitor -i socketcan -c vcan0",
                   "-m can_remote", "canmon emulate -i remote", "canmon monitor -i remote"):
        assert any(wanted in c for c in joined), f"README's 'Live on a CAN bus' has no command with {wanted!r}"
