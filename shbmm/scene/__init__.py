"""Synthetic face scene: identities, rigs (cameras and lights), renderer and sensor."""
