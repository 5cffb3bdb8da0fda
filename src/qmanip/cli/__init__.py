"""The command line, ``qmanip ...`` (:func:`main`)."""

from qmanip.cli.commands import main

__all__ = ["main"]
