"""cm4rasse recordings package."""
