"""``python -m nmbake`` runs the command line."""

from nmbake.cli import main

main()
