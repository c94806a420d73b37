"""Command line: ``mgt <command>``; each command group registers its own sub-parser.

The top layer: may import every stage; nothing imports it.
"""

from mgt.cli.main import main

__all__ = ["main"]
