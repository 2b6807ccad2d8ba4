"""Safety: the hierarchical CBF filter (pure) and the service that wraps it."""
