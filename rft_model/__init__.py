"""rft_model package."""
