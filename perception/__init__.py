"""Camera model and landmark extraction from frames."""
