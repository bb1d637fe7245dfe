"""Debugging a run from its log: ``replay`` onto Zenoh, ``view`` in Foxglove, ``rerun`` one
module against the recording, ``diff`` two runs. One file per command, each with
``add_parser(subparsers)`` and ``run(args) -> exit status``; ``deploy/cli.py`` registers them."""
