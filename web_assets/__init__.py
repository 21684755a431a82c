"""The browser pages (labelling, runs, home): package data, served by ``server.app``."""
