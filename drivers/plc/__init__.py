"""The PLC bus (Modbus RTU): registers, link, driver, emulator, GPS, infrared, CLI."""
