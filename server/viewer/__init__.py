"""What the live and the replay view share: the cell's scene in viser, the panels, and the
viser websocket's wire format."""
