"""Small shared helpers (run outputs, videos)."""
