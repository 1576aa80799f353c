"""Pure state estimation: Kalman filters, frame conversions, time alignment (later issues)."""
