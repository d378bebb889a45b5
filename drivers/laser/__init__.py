"""The Hokuyo URG-04LX (SCIP 2.0): codec, driver, emulator, CLI."""
