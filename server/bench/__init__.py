"""Benchmarks behind ``amr-console bench``: one module per section."""
