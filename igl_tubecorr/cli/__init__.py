"""Command-line interface: ``tubecorr <subcommand>``.

One module per subcommand in this package, each defining ``HELP`` (one
line), ``add_args(parser)`` and ``run(args) -> int``. :mod:`.main` discovers
them, so adding a subcommand is adding a module.
"""
