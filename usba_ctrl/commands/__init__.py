"""One module per ``usba-ctrl`` subcommand (``HELP``, ``add_arguments(parser)``, ``run(args) -> int``,
``summary(result) -> dict``), with ``common`` (shared options) and ``grasp_output`` (the grasp's table and figure)."""
