"""bhq.engine.integrate."""
