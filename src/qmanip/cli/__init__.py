"""The command line, ``qmanip ...``: the parser (:mod:`.parser`), the commands
(:mod:`.commands`), what they share (:mod:`.common`) and print (:mod:`.format`), and
:func:`main` (:mod:`.app`)."""

from qmanip.cli.app import main

__all__ = ["main"]
