"""bhq.engine.run."""
