"""``python -m cliffmap``: the command line."""

from cliffmap.cli.commands import main

main()
