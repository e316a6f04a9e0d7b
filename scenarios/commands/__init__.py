"""One module per `toast` sub-command.

Each module defines ``add_arguments(parser)`` (argparse only, cheap to import) and
``main(args) -> int``; heavy imports (torch, fmpy) happen inside ``main`` so that
``toast --help`` stays fast.
"""
