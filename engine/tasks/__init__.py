"""bhq.engine.tasks."""
