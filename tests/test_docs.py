"""The documentation against its sources: generated reference pages are current, hand-written reference
pages name what the code has, every page is linked and every link resolves, no hand-written page quotes a
dated run."""

import argparse
import json
import re
import sys
from pathlib import Path

import pytest

from usdhair import cli, cli_doc, tokens
from usdhair.output import OutputLayer
from usdhair.validation import OUTPUT_DOC_PREFIX, STITCH_DOC_PREFIX

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"
PAGES = sorted(DOCS.rglob("*.md"))
GENERATED_FROM_A_RUN = {DOCS / "benchmarks.md", DOCS / "gallery.md"}  # say on purpose when and where they were made


def test_cli_reference_is_current():
    assert cli_doc.DOC_PATH.read_text() == cli_doc.reference_markdown(), \
        f"docs/reference/cli.md is stale: regenerate it with `{cli_doc.REGENERATE}`"


def test_cli_reference_has_every_command_and_flag():
    text = cli_doc.reference_markdown()
    for name, _, parser in cli_doc._commands(cli._parser()):
        assert f"## usdhair {name}" in text
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            for flag in action.option_strings:
                assert f"`{flag}`" in text, (name, flag)


def test_benchmarks_page_is_rendered_from_its_figures():
    sys.path.insert(0, str(REPO))
    try:
        from benchmarks import report
    finally:
        sys.path.remove(str(REPO))
    page, svgs = report.render(json.loads(report.FIGURES.read_text()))
    stale = f"docs/benchmarks.md is stale: regenerate it with `{report.COMMAND}` (from docs/benchmarks.json)"
    assert report.PAGE.read_text() == page, stale
    for rel, text in svgs.items():
        assert (DOCS / rel).read_text() == text, stale


def test_validation_reference_names_every_validator():
    text = (DOCS / "reference" / "validation.md").read_text()
    named = set(re.findall(r"`usdhair:(\w+)`", text))
    assert named == set(tokens.VALIDATORS), "docs/reference/validation.md's table must list tokens.VALIDATORS"


def test_output_layer_reference_names_what_the_output_writes():
    text = (DOCS / "reference" / "output-layer.md").read_text()
    for name in (OutputLayer.DEBUG_CLUMP_ID, OutputLayer.DEBUG_BLEND, OutputLayer.DEBUG_COLLISION_WEIGHT,
                 OutputLayer.DISPLAY_COLOR, OUTPUT_DOC_PREFIX.strip(), STITCH_DOC_PREFIX.strip(), "points", "extent"):
        assert f"`{name}" in text, name


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(DOCS)) for p in PAGES])
def test_every_page_says_what_it_is_for_first(page):
    lines = page.read_text().splitlines()
    assert lines[0].startswith("# ") and lines[1] == "" and lines[2].strip(), \
        f"{page.relative_to(REPO)}: a title, then a first paragraph saying what the page is for"


def test_the_index_links_every_page():
    index = (DOCS / "index.md").read_text()
    linked = {(DOCS / m).resolve() for m in re.findall(r"\]\(([^)#]+\.md)\)", index)}
    missing = [str(p.relative_to(DOCS)) for p in PAGES if p.resolve() not in linked and p.name != "index.md"]
    assert missing == [], f"docs/index.md does not link: {missing}"


def _links(page):
    text = page.read_text()
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):  # markdown links, relative to the page
        if not re.match(r"[a-z]+:", target):
            yield target, (page.parent / target)
    for target in re.findall(r"`((?:docs|benchmarks|samples|tests|usdhair)/[\w./-]+\.(?:md|py|png|json))`", text):
        yield target, REPO / target  # a path in backticks is from the repository root


@pytest.mark.parametrize("page", [*PAGES, REPO / "README.md", REPO / "benchmarks" / "README.md"],
                         ids=lambda p: str(p.relative_to(REPO)))
def test_every_link_resolves(page):
    broken = [target for target, path in _links(page) if not path.exists()]
    assert broken == [], f"{page.relative_to(REPO)} links to missing files: {broken}"


DATED = re.compile(r"\b\d{1,2}:\d{2}\s*UTC\b|\b20\d\d-\d\d-\d\d\b|\bcommit [0-9a-f]{7,40}\b|\bload average\b"
                   r"|\bruns? [1-4]\b")


@pytest.mark.parametrize("page", [p for p in PAGES if p not in GENERATED_FROM_A_RUN] + [REPO / "README.md"],
                         ids=lambda p: str(p.relative_to(REPO)))
def test_no_hand_written_page_quotes_a_dated_run(page):
    found = DATED.findall(page.read_text())
    assert found == [], f"{page.relative_to(REPO)} quotes a run ({found}): figures belong in docs/benchmarks.md"
