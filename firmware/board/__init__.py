"""The emulated MCU board: peripherals and the motors wired to them."""
