"""cm4rasse perception package."""
