"""Device wiring: the real drivers (or the sim's emulators) and the in-process sim feed."""
