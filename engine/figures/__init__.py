"""bhq.engine.figures."""
