"""The documentation runs as written: every ``pycon`` block of README.md and of the pages under
docs/ is a doctest whose printed output must match, and every ``qmanip`` line of a ``bash`` block
runs and exits 0 (``reproduce`` and ``report``, which take minutes, are parsed only). Each page
runs in document order in one namespace, in a fresh folder beside a fixture clone of the authors'
repository at ``../authors`` (tests/authors_clone.py), as a reader's shell would be. The
generated reference pages must be current, and every default that ``--help`` prints must be the
constant it describes."""

from __future__ import annotations

import doctest
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: Pages with examples (the generated API pages and the stored report have none to run).
PAGES = sorted(p for p in (ROOT / "docs").rglob("*.md")
               if p.parts[-2] != "api" and p.name not in ("REPORT.md",))
BLOCK = re.compile(r"```(pycon|bash)\n(.*?)```", re.S)
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _commands(text: str):
    """The ``qmanip`` command lines of a shell block (each part of an ``&&`` chain)."""
    for line in text.splitlines():
        words = shlex.split(line, comments=True)
        while words:
            cut = words.index("&&") if "&&" in words else len(words)
            part, words = words[:cut], words[cut + 1:]
            if part and part[0] == "qmanip":
                yield part[1:]


@pytest.fixture
def reader_folder(tmp_path, monkeypatch):
    """A fresh working folder with a fixture clone of the authors' repository at ../authors."""
    import authors_clone

    authors_clone.write(tmp_path / "authors", runs=range(30), which=("dollar-euro", "race-track"))
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    return tmp_path / "work"


def _run_page(path: Path, capsys) -> int:
    """Run ``path``'s blocks in order; returns how many examples and commands ran."""
    from qmanip.cli import main
    from qmanip.cli.parser import build_parser

    text = path.read_text()
    parser, runner = doctest.DocTestParser(), doctest.DocTestRunner(optionflags=FLAGS)
    globs: dict = {"__name__": path.stem}
    ran = 0
    for m in BLOCK.finditer(text):
        kind, body = m.groups()
        line = text[:m.start()].count("\n") + 1
        if kind == "pycon":
            test = parser.get_doctest(body, globs, f"{path.name}:{line}", str(path), line)
            with capsys.disabled():
                result = runner.run(test, clear_globs=False)
            globs = test.globs   # DocTest copies the namespace it is given: carry the copy on
            assert result.failed == 0, f"{path.name}, the block at line {line}: {result.failed} example(s) failed"
            ran += result.attempted
            continue
        for argv in _commands(body):
            if argv and argv[0] in ("reproduce", "report"):
                build_parser(argv[0]).parse_args(argv)   # the options exist as written
                continue
            rc = main(argv)
            assert rc == 0, f"{path.name}:{line}: qmanip {' '.join(argv)}: {capsys.readouterr().err}"
            ran += 1
    return ran


def test_readme_tour_runs_and_prints_what_it_says(reader_folder, capsys):
    assert _run_page(README, capsys) >= 10
    assert len(README.read_text().splitlines()) <= 150
    assert not re.search(r"\bat [0-9a-f]{7,}\b", README.read_text()), "README cites a commit"


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT / "docs")) for p in PAGES])
def test_docs_pages_run_as_written(page, reader_folder, capsys):
    if "gymnasium" in page.name:
        pytest.importorskip("sb3_contrib")
    _run_page(page, capsys)


def test_every_doc_page_with_examples_has_some():
    with_examples = [p for p in PAGES if BLOCK.search(p.read_text())]
    assert len(with_examples) >= 8, [p.name for p in with_examples]


@pytest.mark.skipif("MUTANT_UNDER_TEST" in os.environ, reason="mutmut rewrites the docstrings the index reads")
def test_generated_reference_pages_are_current():
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "reference_pages.py"), "--check"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr


def test_the_site_lists_every_page():
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")} - {"REPORT.md"}
    missing = sorted(p for p in pages if p not in nav)
    assert not missing, f"pages missing from mkdocs.yml's nav: {missing}"


def _help(command: str, option: str) -> str:
    """The help text of ``option`` of ``qmanip command``, and its default."""
    from qmanip.cli.parser import build_parser

    sub = next(a for a in build_parser(command)._actions if a.dest == "command").choices[command]
    act = next(a for a in sub._actions if option in a.option_strings)
    return act.help % {"default": act.default} if "%(default)" in (act.help or "") else act.help, act.default


def test_every_default_in_help_is_the_constant_it_describes():
    import inspect

    import qmanip as qm
    from qmanip import _defaults as d
    from qmanip.bounds.intervals import IntervalModel, count_intervals  # noqa: F401
    from qmanip.domains import grid_world
    from qmanip.learning.methods import Options

    for cmd in ("solve", "bounds"):
        text, default = _help(cmd, "--tol")
        assert default == d.DEFAULT_TOL and f"{d.DEFAULT_TOL:g}" in text
    text, _ = _help("bounds", "--width")
    assert f"default {d.DEFAULT_WIDTH:g}" in text and Options().width == d.DEFAULT_WIDTH
    assert inspect.signature(qm.learn).parameters["width"].default == d.DEFAULT_WIDTH
    assert inspect.signature(qm.learn).parameters["failure_prob"].default == d.DEFAULT_FAILURE_PROB
    assert inspect.signature(count_intervals).parameters["failure_prob"].default == d.DEFAULT_FAILURE_PROB
    text, default = _help("learn", "--seeds")
    assert default == d.PAPER_SEEDS and f"default {d.PAPER_SEEDS}" in text
    assert list(inspect.signature(qm.learn).parameters["seeds"].default) == list(range(d.PAPER_SEEDS))
    text, _ = _help("reproduce", "--seeds")
    assert f"default {d.PAPER_SEEDS}, {d.QUICK_SEEDS} with --quick" in text
    assert _help("reproduce", "--quick")[0].startswith(f"{d.QUICK_SEEDS} seeds at the paper's step budgets")
    assert f"default {d.GRID_SIDE}" in _help("make", "--side")[0]
    assert f"default {d.GRID_SPACING}" in _help("make", "--spacing")[0]
    assert inspect.signature(grid_world.build).parameters["n"].default == d.GRID_SIDE
    for cmd in ("bounds", "learn"):
        text, default = _help(cmd, "--delta")
        assert default == 0.0 and "default 0" in text
    from qmanip.experiments.runner import reproduce

    assert inspect.signature(reproduce).parameters["seeds"].default == d.PAPER_SEEDS
