"""The published results are the committed database's: results/report.md and the summary RESULTS.md opens with
are, byte for byte, what `tirl report` renders from results/tirl.db today."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tirl.experiments.store import Store
from tirl.report import load_results, render

ROOT = Path(__file__).resolve().parents[1]
BEGIN = "<!-- generated: tirl report --db results/tirl.db --summary (tests/test_published.py checks it) -->\n"
END = "<!-- end of the generated summary -->\n"


@pytest.fixture(scope="module")
def published(tmp_path_factory) -> Store:
    """The committed database, copied so that opening it (SQLite WAL files) leaves the checkout as it is."""
    copy = tmp_path_factory.mktemp("published") / "tirl.db"
    shutil.copyfile(ROOT / "results" / "tirl.db", copy)
    return Store(copy)


def quoted_block(text: str) -> str:
    """What RESULTS.md quotes between its markers (exactly one block)."""
    assert text.count(BEGIN) == 1 and text.count(END) == 1, "RESULTS.md must quote the summary once, between markers"
    return text.split(BEGIN)[1].split(END)[0]


def test_results_md_opens_with_the_summary_of_the_committed_database(published):
    text = (ROOT / "RESULTS.md").read_text()
    assert text.index(BEGIN) < text.index("\n## ")  # the answer comes first, the details after
    assert quoted_block(text) == render(load_results(published), "md", summary=True)


def test_the_committed_report_is_the_committed_database_rendered(published):
    assert (ROOT / "results" / "report.md").read_text() == render(load_results(published), "md", paper=True)


def test_a_changed_number_is_caught():
    rendered = "| SAC | 5 | 2e4 | -4.33 ± 0.28 |\n"
    text = f"# Results\n\n{BEGIN}{rendered}{END}\n## Details\n"
    assert quoted_block(text) == rendered
    assert quoted_block(text.replace("-4.33", "-4.32")) != rendered
    with pytest.raises(AssertionError):
        quoted_block(text + BEGIN)  # a second, stale copy is not allowed either
