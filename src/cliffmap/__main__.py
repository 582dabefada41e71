"""``python -m cliffmap``: the command line."""

from cliffmap.cli import main

main()
