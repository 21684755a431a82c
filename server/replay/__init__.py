"""Replaying MCAP sessions: the recordings listing, the replay host and its viser view."""
