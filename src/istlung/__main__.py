"""``python -m istlung``: the ``istlung`` command (:func:`istlung.cli.main`)."""

from istlung.cli import main

main()
