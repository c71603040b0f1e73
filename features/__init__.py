"""features: see README.md (built by later issues)."""
