"""cm4rasse server package."""
