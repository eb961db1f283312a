"""dem package."""
