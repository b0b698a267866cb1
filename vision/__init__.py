"""Camera sources, the marker tracker, calibration and the synthetic camera."""
