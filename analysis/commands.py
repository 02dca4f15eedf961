"""The analysis subcommands of `manylights` (variance, compare, ...), each a thin layer
over manylights.analysis."""


def add_commands(subparsers) -> None:
    """Add the analysis subcommands to the `manylights` parser."""
