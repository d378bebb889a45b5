"""Byte transports, the null-modem pair and the emulator hosts."""
