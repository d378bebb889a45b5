"""The simulated robot and its world, feeding the byte-level emulators in ``drivers``."""
