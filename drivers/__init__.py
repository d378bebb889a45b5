"""Device drivers: sans-I/O codecs, URL-selected transports, drivers and byte-level emulators.

This package imports nothing from ``mapping``, ``server`` or ``sim``.
"""
