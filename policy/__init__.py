"""cm4rasse policy package."""
