"""The ``amr-console`` command line, one module per command group."""
