"""Every snippet of the README runs as written: the Python blocks in order in one namespace,
and every `qmanip` line of the shell blocks (the long `reproduce`/`report` runs are parsed,
not run: CI runs the quick reproduction itself)."""

import re
import shlex
from pathlib import Path

import pytest

from qmanip.cli import main
from qmanip.cli.parser import build_parser

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```(python|bash)\n(.*?)```", README.read_text(), re.S)


def _commands(text: str):
    for line in text.splitlines():
        words = shlex.split(line, comments=True)
        while words:
            cut = words.index("&&") if "&&" in words else len(words)
            part, words = words[:cut], words[cut + 1:]
            if part and part[0] == "qmanip":
                yield part[1:]


@pytest.mark.slow
def test_readme_snippets_run_as_written(tmp_path, monkeypatch, capsys):
    import authors_clone

    # the README's clone of the authors' repository sits at ../authors: a fixture in its layout
    authors_clone.write(tmp_path / "authors", runs=range(30), which=("dollar-euro", "race-track"))
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    ns: dict = {}
    ran = 0
    for kind, text in BLOCKS:
        if kind == "python":
            exec(compile(text, str(README), "exec"), ns)
            ran += 1
            continue
        for argv in _commands(text):
            if argv and argv[0] in ("reproduce", "report"):
                build_parser(argv[0]).parse_args(argv)  # the options exist as written
                continue
            assert main(argv) == 0, f"qmanip {' '.join(argv)}: {capsys.readouterr().err}"
            ran += 1
    assert ran > 15
