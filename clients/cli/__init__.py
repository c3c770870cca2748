"""The `handgraph` command line: one module per command (or per group of close commands), each
with ``add_parser(sub)`` and the ``run(args)`` it sets; :mod:`.main` builds the parser from them
and :mod:`.errors` says which errors are bad input. The console script is ``.main:main``."""
