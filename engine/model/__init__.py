"""bhq.engine.model."""
