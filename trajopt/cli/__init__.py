"""The ``trajopt`` command line (:func:`main`, in :mod:`.commands`); the parsers' checks are in
:mod:`.args`."""

from trajopt.cli.commands import main

__all__ = ["main"]
