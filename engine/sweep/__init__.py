"""bhq.engine.sweep."""
