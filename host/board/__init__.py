"""Working with a board over the link: the serial plant, gauge calibration and the wiring doctor."""
