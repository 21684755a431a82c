"""The only package that knows HTTP: the FastAPI app and CLI on top; the live view (``live``),
the replay (``replay``) and the labelling routes (``labelling``) below them; the viser drawing
shared by live and replay (``viewer``); jobs, auth and API models at the bottom."""
