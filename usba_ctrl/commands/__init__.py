"""One module per ``usba-ctrl`` subcommand: ``HELP``, ``add_arguments(parser)``, ``run(args) -> int``."""
