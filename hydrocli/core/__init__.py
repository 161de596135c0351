"""The lowest layer: small tables every other package may use (they import nothing of hydrocli)."""
