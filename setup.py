"""Build hook only (the metadata is in pyproject.toml): a wheel or a plain ``pip install .`` from a
git checkout records the checkout's commit in ``qmanip/_commit.txt``, so results written by an
installed copy still carry the commit they came from (an editable install asks git directly)."""

import subprocess
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


def _commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if r.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return r.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


class BuildWithCommit(build_py):
    def run(self):
        super().run()
        commit = _commit()
        if commit and not getattr(self, "editable_mode", False):
            target = Path(self.build_lib) / "qmanip" / "_commit.txt"
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(commit + "\n")


setup(cmdclass={"build_py": BuildWithCommit})
