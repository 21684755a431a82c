"""The labelling page's REST routes and the label files they read and write."""
