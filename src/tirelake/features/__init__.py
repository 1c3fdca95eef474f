"""Contact-patch features: revolutions, the patch, the sensor's self-calibration, windows, labels."""
