"""headland: crop-row masks to rover missions."""
