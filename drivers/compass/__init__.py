"""Compass/AHRS: NMEA, HMR3000 and Xsens codecs, driver, emulator, CLI."""
