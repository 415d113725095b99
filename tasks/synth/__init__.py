"""The synthetic ground-truth oracle: broadcast-like hockey video with exact truth."""
